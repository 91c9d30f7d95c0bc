"""Self-contacts found on the performer (core.self_contacts) and carried to the target
(core.contact_transfer): every contact type on a synthetic pose whose landing point is known.

The performer is the broad synthetic character; the target is the same body scaled by
:data:`SCALE` (so the corresponding point of any body point is that point scaled), posed with its
arms hanging. Each contact must land, on the target, within 1.5 cm of the performer's contact
point scaled."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from r2et_blender.core import contact_features as CF
from r2et_blender.core import contact_transfer as CT
from r2et_blender.core import kinematics
from r2et_blender.core import quaternion as Q
from r2et_blender.core import self_contacts as SC
from r2et_blender.core import skeleton
from r2et_blender.core.types import Motion
from r2et_blender.r2et import inference as r2et_inference
from test_contact_guard import pose
from test_contact_step import fixed_networks

SCALE = 1.25
J = skeleton.JOINT_INDEX
T = 3


@pytest.fixture(scope="module")
def big_geo(broad_character):
    c = broad_character
    return CF.geometry(c.offsets * SCALE, np.asarray(c.vertices, dtype=np.float64) * SCALE, c.weights)


@pytest.fixture(scope="module")
def wide_geo():
    from r2et_blender.training import synthetic

    c = synthetic.synthetic_character("wide", width=2.2, limb_radius=0.05, resolution=8)
    return CF.geometry(c.offsets, c.vertices, c.weights)


def surface(geo, joint, height, angle, out=0.0):
    """A point ``out`` metres off the hull of ``joint`` (root at the origin, spine unposed)."""
    p, n = SC.surface_point(geo, joint, height, angle)
    return p - geo.offsets[0] + n * out


def folded(geo, frames=T):
    from r2et_blender.evaluation.contact_set import contact_pose

    return np.tile(contact_pose(geo, "folded"), (frames, 1, 1))


def reach(geo, arm, wrist, frames=T):
    return CT.two_bone_ik(pose(frames), geo.offsets, arm, np.tile(wrist, (frames, 1)))


def nearest_point(geo, q, region):
    """(T, 3) the region's sample point nearest the body and (T,) its distance."""
    x, world, pos = SC.posed_points(geo, q)
    d = SC.part_distances(geo, x[:, region], world, pos).min(axis=-1)
    d = np.where(geo.point_valid[region], d, np.inf)
    k = d.argmin(axis=-1)
    return x[np.arange(len(q)), region, k], d[np.arange(len(q)), k]


def landing_error(geo, q, region, expected):
    x = SC.posed_points(geo, q)[0][:, region]
    x = x[:, geo.point_valid[region]]
    return np.linalg.norm(x - expected[:, None], axis=-1).min(axis=-1)


def test_surface_point_and_locate_are_inverse(broad_geo):
    for p, joint in enumerate(broad_geo.part_joints):
        h = np.array([0.2, 0.5, 0.8])
        a = np.array([0.0, 1.0, -2.5])
        sp, n = SC.surface_point(broad_geo, int(joint), h, a)
        assert np.allclose(np.linalg.norm(n, axis=-1), 1.0)
        hull = broad_geo.hulls[p]
        assert np.abs((sp @ hull.normals.T + hull.offsets).max(axis=-1)).max() < 1e-9   # on the hull
        h2, a2 = SC.locate(broad_geo, p, sp)
        assert np.allclose(h2, h) and np.allclose(np.angle(np.exp(1j * (a2 - a))), 0.0, atol=1e-9)
    nan, _ = SC.surface_point(broad_geo, J["LeftHand"], 0.5, 0.0)    # no hull of that part
    assert np.isnan(nan).all()


def test_two_bone_ik_reaches_keeps_the_elbow_side_and_the_hand(broad_geo):
    q = pose(2, left_fold=0.6)
    world, pos = kinematics.forward_kinematics(q, broad_geo.offsets, root_position=np.zeros((2, 3)))
    shoulder, elbow = pos[:, J["LeftArm"]], pos[:, J["LeftForeArm"]]
    goal = np.array([[0.05, 0.35, 0.25], [0.9, 0.3, 0.0]])           # reachable; beyond reach
    out = CT.two_bone_ik(q, broad_geo.offsets, 0, goal)
    w2, p2 = kinematics.forward_kinematics(out, broad_geo.offsets, root_position=np.zeros((2, 3)))
    assert np.linalg.norm(p2[0, J["LeftHand"]] - goal[0]) < 1e-6
    reach_len = np.linalg.norm(broad_geo.offsets[[J["LeftForeArm"], J["LeftHand"]]], axis=-1).sum()
    direction = (goal[1] - shoulder[1]) / np.linalg.norm(goal[1] - shoulder[1])
    assert np.allclose(p2[1, J["LeftHand"]], shoulder[1] + direction * reach_len, atol=1e-4)
    # the elbow stays on the side of the line shoulder → target where the pose had it
    u = (goal[0] - shoulder[0]) / np.linalg.norm(goal[0] - shoulder[0])
    side = lambda e: (e - shoulder[0]) - ((e - shoulder[0]) @ u) * u      # noqa: E731
    assert side(p2[0, J["LeftForeArm"]]) @ side(elbow[0]) > 0
    assert np.allclose(np.abs((Q.standardize(w2[:, J["LeftHand"]]) * Q.standardize(world[:, J["LeftHand"]])).sum(-1)), 1.0)
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in (J["LeftArm"], J["LeftForeArm"], J["LeftHand"])]
    assert np.array_equal(out[:, others], q[:, others])


@pytest.mark.parametrize("case", ["hand_torso", "hand_head", "forearm_torso"])
def test_a_body_contact_lands_where_the_performer_made_it(broad_geo, big_geo, case):
    arm, region = (1, 1) if case == "hand_torso" else (0, 0) if case == "hand_head" else (1, 3)
    if case == "hand_torso":       # the right hand on the side of the hips
        q_perf = pose(T, right_fold=1.15)
    elif case == "hand_head":      # the left hand on the left side of the head
        q_perf = reach(broad_geo, 0, surface(broad_geo, J["Head"], 0.5, np.pi / 2, out=0.03))
    else:                          # folded arms (the validation set's pose), the right forearm measured
        q_perf = folded(broad_geo)
    contacts = SC.find(broad_geo, q_perf)
    assert (contacts.kind[:, arm] == SC.TYPES.index(case)).all()
    other = 1 - arm
    assert (contacts.kind[:, other] == (SC.TYPES.index(case) if case == "forearm_torso" else -1)).all()
    assert np.allclose(contacts.weight[:, arm].sum(-1), 1.0)
    point, dist = nearest_point(broad_geo, q_perf, region)
    assert (dist < SC.BODY_TOUCH_M).all()
    expected = point * SCALE                  # the corresponding point of the scaled body
    q_target = pose(T)
    before = landing_error(big_geo, q_target, region, expected)
    out, report = CT.transfer(big_geo, q_target, contacts)
    err = landing_error(big_geo, out, region, expected)
    assert (before > 0.1).all() and (err < 0.015).all(), (before, err)
    assert (report.weight[:, arm] == 1.0).all()
    assert (CF.region_distances(big_geo, out)[0][:, region] > -0.01).all()     # resting, not buried
    if case == "forearm_torso":
        return
    assert (report.weight[:, other] == 0.0).all()
    untouched = [j for j in range(skeleton.NUM_JOINTS) if j not in CT.ARMS[arm][1:]]
    assert np.array_equal(out[:, untouched], q_target[:, untouched])


def clap_pose(geo, forward):
    """Both wrists in front of the chest, ``forward`` metres before the chest joint, the hanging
    hands' surfaces touching."""
    chest = kinematics.rest_positions(geo.offsets)[J["Spine2"]] - geo.offsets[0]
    q = reach(geo, 0, chest + [0.035, 0.0, forward])
    return CT.two_bone_ik(q, geo.offsets, 1, np.tile(chest + [-0.035, 0.0, forward], (T, 1)))


def test_a_clap_stays_a_clap_placed_as_the_performers(broad_geo, big_geo):
    q_perf = clap_pose(broad_geo, 0.3)
    contacts = SC.find(broad_geo, q_perf)
    assert (contacts.kind == SC.TYPES.index("hand_hand")).all() and np.allclose(contacts.weight[..., 0], 1.0)
    wrists = kinematics.forward_kinematics(q_perf, broad_geo.offsets, root_position=np.zeros((T, 3)))[1][:, [17, 21]]
    out, _ = CT.transfer(big_geo, pose(T), contacts)
    got = kinematics.forward_kinematics(out, big_geo.offsets, root_position=np.zeros((T, 3)))[1][:, [17, 21]]
    assert np.abs(got - wrists * SCALE).max() < 1e-4            # in front of the chest as the performer's, scaled
    x = SC.posed_points(big_geo, out)[0]
    assert (SC.hand_gap(x) < SC.HAND_HAND_TOUCH_M).all()


def test_a_clap_near_the_chest_is_pushed_out_of_a_bulkier_body(broad_geo, wide_geo):
    q_perf = clap_pose(broad_geo, 0.19)
    contacts = SC.find(broad_geo, q_perf)
    assert (contacts.kind == SC.TYPES.index("hand_hand")).all()
    x0, world, pos = SC.posed_points(wide_geo, CT.two_bone_ik(CT.two_bone_ik(
        pose(T), wide_geo.offsets, 0, (contacts.wrists_chest[:, 0] * wide_geo.height) + pos_chest(wide_geo)),
        wide_geo.offsets, 1, (contacts.wrists_chest[:, 1] * wide_geo.height) + pos_chest(wide_geo)))
    assert (SC.part_distances(wide_geo, x0[:, :2], world, pos).min() < -0.02)   # unpushed: inside the wide body
    out, _ = CT.transfer(wide_geo, pose(T), contacts)
    d = CF.region_distances(wide_geo, out, 2)[0]
    assert (d > -0.01).all()
    assert (SC.hand_gap(SC.posed_points(wide_geo, out)[0]) < SC.HAND_HAND_TOUCH_M).all()


def test_clap_weight_is_finds_hand_hand_weight(broad_geo):
    t = 30
    q = pose(t)
    q[10:20] = clap_pose(broad_geo, 0.3)[:1]
    found, weight = SC.find(broad_geo, q), SC.clap_weight(broad_geo, q)
    assert np.array_equal(weight, found.weight[:, 0, 0]) and np.array_equal(weight, found.weight[:, 1, 0])
    assert np.allclose(weight[10:20], 1.0) and (weight[:10] < 1.0).all() and (weight[20:] < 1.0).all()
    assert SC.clap_weight(broad_geo, pose(t)) is None and SC.clap_weight(None, q) is None


def test_retarget_keeps_the_performers_clap(broad_character):
    """Through :func:`r2et_inference.retarget` with the checks (networks that change nothing): the
    broad performer's clap onto the wide body, in whose belly the copied forearms sink. The
    push-out takes each arm out its own way and pulls the hands apart; with the claps held (``r2et_claps``)
    they come out as one."""
    from r2et_blender.training import synthetic

    wide = synthetic.synthetic_character("wide", width=2.2, limb_radius=0.05, resolution=8).character()
    geo = CF.geometry(wide.offsets, wide.vertices, wide.weights)
    perf = broad_character.character()
    t = 12
    q = np.tile(clap_pose(CF.geometry(perf.offsets, perf.vertices, perf.weights), 0.25)[:1], (t, 1, 1))
    motion = Motion(name="clap", rotations=q, root_positions=np.tile(perf.offsets[0], (t, 1)), fps=30.0,
                    offsets=perf.offsets, source=perf)
    same = SimpleNamespace(skeleton=lambda q, g_a, g_b: q, shape=lambda q, g, pa, pb, c: (q, np.ones(q.shape[:3])))
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    gap = lambda r: SC.hand_gap(SC.posed_points(geo, r.rotations)[0])  # noqa: E731
    assert (SC.hand_gap(SC.posed_points(geo, q)[0]) < SC.HAND_HAND_TOUCH_M).all()   # Copy: together, inside
    assert (CF.region_distances(geo, q)[0][:, 2:] < -0.02).all()                      # the forearms in the belly
    kept = r2et_inference.retarget(_Checked(True), motion, wide, same, phi)
    assert (gap(kept) < SC.HAND_HAND_TOUCH_M).all() and np.allclose(kept.info["claps"], 1.0)
    assert (CF.region_distances(geo, kept.rotations)[0][:, :2] > -0.005).all()
    apart = r2et_inference.retarget(_Checked(False), motion, wide, same, phi)
    assert (gap(apart) > 0.1).all() and apart.info["claps"] is None


class _Checked(r2et_inference.InferenceSettings):
    name = "checked"

    def __init__(self, claps: bool):
        self._set_inference(1.0, None, None, None, 16, r2et_inference.DEFAULT_SMOOTHING_S, {}, carry_claps=claps)


def pos_chest(geo):
    return kinematics.rest_positions(geo.offsets)[J["Spine2"]] - geo.offsets[0]


def test_contacts_ease_in_and_out_and_only_touching_frames_move(broad_geo, big_geo):
    t = 40
    q_perf = pose(t)
    q_perf[15:25] = pose(10, right_fold=1.15)
    contacts = SC.find(broad_geo, q_perf)
    w = contacts.weight[:, 1].sum(-1)
    assert (contacts.kind[15:25, 1] == 1).all() and (contacts.kind[:15] == -1).all()
    assert np.allclose(w[17:23], 1.0) and (w[:2] == 0).all() and (w[-2:] == 0).all()
    assert np.abs(np.diff(w)).max() < 0.5 and (w[13:15] > 0).all()          # eased in before the touch
    assert (contacts.hand.joint[13:15, 1] == contacts.hand.joint[15, 1]).all()   # held from the touch
    q_target = pose(t)
    out, report = CT.transfer(big_geo, q_target, contacts)
    still = report.weight.sum(-1) == 0
    assert still[:2].all() and np.array_equal(out[still], q_target[still])
    wrist = kinematics.forward_kinematics(out, big_geo.offsets)[1][:, J["RightHand"]]
    assert np.linalg.norm(np.diff(wrist, axis=0), axis=-1).max() < 0.1


def test_a_hanging_forearm_on_the_body_is_no_folded_arm(broad_geo):
    q = pose(T, left_fold=0.0)
    q[:, J["LeftArm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], -1.45)   # arm straight down, against the side
    x, world, pos = SC.posed_points(broad_geo, q)
    assert (SC.part_distances(broad_geo, x[:, 2], world, pos).min(axis=(-1, -2)) < SC.BODY_TOUCH_M).all()
    contacts = SC.find(broad_geo, q)
    assert (contacts.kind[:, 0] != SC.TYPES.index("forearm_torso")).all()


def test_nothing_without_a_body_or_a_contact(broad_geo, big_geo):
    q = pose(4, left_fold=1.15)
    assert SC.find(None, q) is None
    out, report = CT.transfer(big_geo, q, None)
    assert np.array_equal(out, q) and report.frames_moved == 0
    far = SC.find(broad_geo, pose(4))
    assert (far.kind == -1).all() and (far.weight == 0).all()
    out, report = CT.transfer(big_geo, pose(4), far)
    assert np.array_equal(out, pose(4)) and report.frames_moved == 0
    with pytest.raises(ValueError, match="frames"):
        CT.transfer(big_geo, pose(5), far)


class _Settings(r2et_inference.InferenceSettings):
    name = "test"

    def __init__(self, transfer: bool):
        self._set_inference(1.0, None, None, None, 16, r2et_inference.DEFAULT_SMOOTHING_S, {},
                            guard=False, contact_step=True, checks=False)
        self.contact_transfer = transfer


def test_retarget_carries_the_performers_contact_instead_of_the_nearest_surface_step(broad_character):
    """Through :func:`r2et_inference.retarget`, networks that hold the target's hands hanging: with
    the transfer on, the performer's hand on the side of its hips lands on the target's hips
    there (in q^γ and q^{γ+φ}); without a performer body nothing is carried."""
    target = broad_character.character()
    t = 12
    q_perf = pose(t, right_fold=1.15)
    motion = Motion(name="hips", rotations=q_perf, root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets, source=target)
    hang = pose(1)[0].astype(np.float32)

    forward = fixed_networks(hang)
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    expected, _d = nearest_point(geo, q_perf, 1)
    carried = r2et_inference.retarget(_Settings(True), motion, target, forward, phi)
    assert (landing_error(geo, carried.rotations, 1, expected) < 0.015).all()
    assert np.allclose(carried.info["contact_step"][:, 1], 1.0) and (carried.info["contact_step"][:, 0] == 0).all()
    # q^γ carries it as well, so that any balance (re-)blend of the two keeps the contact
    assert (landing_error(geo, carried.info["q_sem"], 1, expected) < 0.015).all()
    assert (landing_error(geo, carried.info["q_shape"], 1, expected) < 0.015).all()
    unknown = Motion(name="bvh", rotations=q_perf, root_positions=motion.root_positions, fps=30.0, offsets=target.offsets)
    no_fit = _Settings(True)
    no_fit.fit_performer = False
    r = r2et_inference.retarget(no_fit, unknown, target, forward, phi)
    assert (landing_error(geo, r.rotations, 1, expected) > 0.05).all()


def test_self_contact_measures(broad_geo, big_geo):
    """The benchmark's measures (evaluation.self_contact): the performer's own pose on its own
    body keeps every contact where it is; arms left hanging keep none; the carried pose keeps them
    within 1.5 cm of where they belong."""
    from r2et_blender.evaluation.self_contact import ContactAcc, measure

    q_head = reach(broad_geo, 0, surface(broad_geo, J["Head"], 0.5, np.pi / 2, out=0.03))
    q_perf = np.concatenate([pose(T, right_fold=1.15), q_head, clap_pose(broad_geo, 0.3),
                             folded(broad_geo)])
    contacts = SC.find(broad_geo, q_perf, smoothing_frames=0)
    itself = measure(broad_geo, q_perf, broad_geo, q_perf, contacts)
    for kind in SC.TYPES:
        assert itself[kind]["kept"] and all(itself[kind]["kept"]), kind
        if kind != "hand_hand":
            assert max(itself[kind]["error_cm"]) < 1.5, kind
    hanging = measure(broad_geo, q_perf, big_geo, pose(len(q_perf)), contacts)
    assert not any(v for kind in SC.TYPES for v in hanging[kind]["kept"])
    carried = measure(broad_geo, q_perf, big_geo, CT.transfer(big_geo, pose(len(q_perf)), contacts)[0], contacts)
    acc = ContactAcc()
    acc.add(carried)
    summary = acc.summary()
    for kind in (*SC.TYPES, "hand_body"):
        assert summary[kind]["kept_pct"] == 100.0 and summary[kind]["frames"] > 0, kind
        if kind != "hand_hand":
            assert summary[kind]["location_error_median_cm"] < 1.5, kind
    assert summary["hand_body"]["frames"] == sum(summary[k]["frames"] for k in SC.TYPES[1:])
