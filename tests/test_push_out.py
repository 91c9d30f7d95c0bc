"""The push-out (core.push_out): an arm whose hand or forearm lies inside the target's body is
rotated out of it by its own chain only, by about as much as it was inside; arms outside the
body, frames it may not touch and the rest of the skeleton stay as they were."""
from __future__ import annotations

import numpy as np

from r2et_blender.core import contact_features as CF
from r2et_blender.core import kinematics
from r2et_blender.core import push_out as P
from r2et_blender.core import quaternion as Q
from r2et_blender.core import skeleton
from r2et_blender.core.types import Motion
from r2et_blender.r2et import inference as r2et_inference
from test_contact_guard import pose
from test_contact_step import fixed_networks

LEFT = list(skeleton.LIMB_JOINTS["left_arm"])
HOVER = 0.9   # forearm fold that holds the hand about 6.5 cm in front of the broad body
SUNK = 2.5    # … about 4.5 cm inside it


def arm_depth(geo, q, arm: int) -> np.ndarray:
    """(T,) the signed distance of the arm's deeper region (hand or forearm) to the body."""
    d = CF.region_distances(geo, q)[0]
    hand, forearm = P.ARMS[arm][1]
    return np.minimum(d[:, hand], d[:, forearm])


def test_point_distances_hold_each_regions_nearest_point(broad_geo):
    q = np.concatenate([pose(1, left_fold=f, right_fold=f / 2) for f in (SUNK, 2.0, 1.6, HOVER)])
    d, x, part = CF.point_distances(broad_geo, q)
    assert d.shape == x.shape[:-1] == part.shape == (4, len(CF.REGIONS), CF.POINTS_PER_REGION)
    assert np.allclose(d.min(axis=-1), CF.region_distances(broad_geo, q)[0], atol=1e-12)
    assert ((part >= 0) & (part < broad_geo.num_parts)).all()


def test_a_sunk_arm_comes_out_to_the_surface_with_its_own_chain(broad_geo):
    t = 8
    q = pose(t, left_fold=SUNK, right_fold=HOVER)
    q[:, skeleton.JOINT_INDEX["LeftUpLeg"]] = Q.from_axis_angle([1.0, 0.0, 0.0], 0.2)
    keep = q.copy()
    assert (arm_depth(broad_geo, q, 0) < -0.03).all()
    out, report = P.push_out(broad_geo, q, smoothing_frames=0)
    assert np.array_equal(q, keep)                                   # the input is not modified
    after = arm_depth(broad_geo, out, 0)
    assert (after > -0.003).all() and (after < 0.02).all()           # out, and not pushed far beyond
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in LEFT]
    assert np.array_equal(out[:, others], q[:, others])              # right arm, legs, spine as they were
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    assert report.pushed[:, 0].all() and not report.pushed[:, 1].any()
    assert (report.depth_m[:, 0] > 0.03).all() and report.frames_pushed == t
    # the forearm crosses the whole torso here: the arm turns out of it, a lot, but stays an arm
    wrist = skeleton.JOINT_INDEX["LeftHand"]
    moved = np.linalg.norm(kinematics.forward_kinematics(out, broad_geo.offsets)[1][:, wrist]
                           - kinematics.forward_kinematics(q, broad_geo.offsets)[1][:, wrist], axis=-1)
    assert (moved > report.depth_m[:, 0]).all() and (moved < 0.3).all()
    assert "left arm on 8 of 8 frames" in P.summary(report.pushed)


def test_nothing_moves_outside_the_body_where_it_may_not_or_without_geometry(broad_geo):
    q = pose(6, left_fold=HOVER, right_fold=HOVER)
    out, report = P.push_out(broad_geo, q)
    assert np.array_equal(out, q) and report.frames_pushed == 0 and P.summary(report.pushed) == ""
    sunk = pose(6, left_fold=SUNK)
    out, report = P.push_out(broad_geo, sunk, active=np.zeros((6, 2), dtype=bool))
    assert np.array_equal(out, sunk) and report.frames_pushed == 0
    out, report = P.push_out(None, sunk)
    assert np.array_equal(out, sunk)


def test_the_arm_eases_out_and_back(broad_geo):
    t = 40
    q = pose(t, left_fold=HOVER)
    q[15:25] = pose(10, left_fold=SUNK)
    out, report = P.push_out(broad_geo, q)
    angle = Q.angle_between(q[:, LEFT], out[:, LEFT]).max(axis=-1)
    assert angle[:10].max() < 1e-6 and angle[-10:].max() < 1e-6     # far frames untouched
    assert angle[14] > 1e-4 and angle[25] > 1e-4                     # the neighbours ease in and out
    assert np.abs(np.diff(angle)).max() < 0.6 * angle.max()          # no pop
    assert (arm_depth(broad_geo, out[17:23], 0) > -0.01).all()


class _Settings(r2et_inference.InferenceSettings):
    name = "fake_r2et"

    def __init__(self, push: bool, upper: bool = True):
        self._set_inference(1.0, None, None, None, 16, r2et_inference.DEFAULT_SMOOTHING_S, {},
                            guard=True, contact_step=True, checks=True, push_out=push, fit_performer=False,
                            push_upper_arms=upper)


def test_retarget_pushes_the_shape_intermediate_out_and_keeps_the_semantic_one(broad_character):
    """Through :func:`r2et_inference.retarget`: networks that sink the target's left hand into
    its body, for a performer (a BVH: no body, none fitted) whose pose is the same. With the push-out the arm
    comes out in q^{γ+φ} and so in the result at full strength; q^γ stays the skeleton-aware pose
    (the balance sliders still go from one to the other); the report says on which frames. The
    right arm hangs with its upper arm 1.6 cm in the broad body's side, as deep as Copy has it:
    the upper-arm push leaves it there."""
    target = broad_character.character()
    t = 12
    sunk = pose(1, left_fold=SUNK)[0].astype(np.float32)
    motion = Motion(name="sunk", rotations=pose(t, left_fold=SUNK),
                    root_positions=np.tile(target.offsets[0], (t, 1)), fps=30.0, offsets=target.offsets)
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    pushed = r2et_inference.retarget(_Settings(True), motion, target, fixed_networks(sunk), phi)
    assert (arm_depth(geo, pushed.info["q_shape"], 0) > -0.01).all()
    assert (arm_depth(geo, pushed.rotations, 0) > -0.01).all()
    assert (arm_depth(geo, pushed.info["q_sem"], 0) < -0.03).all()
    assert pushed.info["push_out"][:, 0].all() and not pushed.info["push_out"][:, 1].any()
    kept = r2et_inference.retarget(_Settings(False), motion, target, fixed_networks(sunk), phi)
    assert kept.info["push_out"] is None and (arm_depth(geo, kept.rotations, 0) < -0.03).all()


def sunk_clap(broad_geo, t: int):
    """(t, 22, 4): the hands together 12 cm in front of the broad body's chest, a little low, so
    that they sink in its belly; and the hands' gap (m) of a pose."""
    from r2et_blender.core import contact_transfer as CT
    from r2et_blender.core import self_contacts as SC

    chest = kinematics.rest_positions(broad_geo.offsets)[skeleton.JOINT_INDEX["Spine1"]] - broad_geo.offsets[0]
    q = CT.two_bone_ik(pose(t), broad_geo.offsets, 0, np.tile(chest + [0.03, -0.05, 0.12], (t, 1)))
    q = CT.two_bone_ik(q, broad_geo.offsets, 1, np.tile(chest + [-0.03, -0.05, 0.12], (t, 1)))
    return q, (lambda r: SC.hand_gap(SC.posed_points(broad_geo, r)[0]))


def test_hold_together_moves_a_clap_out_as_one(broad_geo):
    """Hands together in front of the broad body's belly, sunk in it: the push-out takes each
    out its own way and pulls them apart; held together (a clap), both move by the larger of the
    two displacements, so they stay together and out of the body, palms as they were."""
    q, gap = sunk_clap(broad_geo, 6)
    assert (gap(q) < 0.02).all() and (CF.region_distances(broad_geo, q)[0][:, :2] < -0.01).all()
    pushed, _ = P.push_out(broad_geo, q)
    weight = np.array([0.0, 0.5, 1.0, 1.0, 1.0, 0.0])
    held = P.hold_together(q, pushed, broad_geo.offsets, weight)
    assert np.array_equal(held[[0, 5]], pushed[[0, 5]])                 # weight 0: the push as it was
    assert (gap(pushed)[2:5] > gap(q)[2:5] + 0.01).all()
    assert (gap(held)[2:5] < gap(q)[2:5] + 0.005).all()                 # still together
    assert (CF.region_distances(broad_geo, held)[0][2:5, :2] > -0.01).all()   # and out of the body
    world = lambda r: kinematics.forward_kinematics(r, broad_geo.offsets)[0]  # noqa: E731
    hands = [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]]
    assert np.allclose(np.abs((world(held)[2:5, hands] * world(q)[2:5, hands]).sum(-1)), 1.0, atol=1e-9)


def test_the_guarded_hold_lets_go_where_it_would_sink_a_hand(broad_geo):
    """Hands together just in front of the broad body; one of them moved into the body (as
    a contact step towards the body would). The shared displacement takes the other hand in as
    well; with the body given, the hold lets go there and that hand stays where it was."""
    from r2et_blender.core import contact_transfer as CT

    t = 5
    chest = kinematics.rest_positions(broad_geo.offsets)[skeleton.JOINT_INDEX["Spine1"]] - broad_geo.offsets[0]
    q = CT.two_bone_ik(pose(t), broad_geo.offsets, 0, np.tile(chest + [0.03, -0.05, 0.25], (t, 1)))
    q = CT.two_bone_ik(q, broad_geo.offsets, 1, np.tile(chest + [-0.03, -0.05, 0.25], (t, 1)))
    assert (CF.region_distances(broad_geo, q)[0][:, :2] > 0.0).all()
    wrist = kinematics.forward_kinematics(q, broad_geo.offsets, root_position=np.zeros((t, 3)))[1]
    moved = CT.two_bone_ik(q, broad_geo.offsets, 0, wrist[:, skeleton.JOINT_INDEX["LeftHand"]] - [0.0, 0.0, 0.2])
    d_moved = CF.region_distances(broad_geo, moved)[0]
    assert (d_moved[:, 0] < -0.015).all() and (d_moved[:, 1] > 0.0).all()
    weight = np.ones(t)
    blind = P.hold_together(q, moved, broad_geo.offsets, weight)
    assert (CF.region_distances(broad_geo, blind)[0][:, 1] < -0.015).all()     # the right hand follows in
    guarded = P.hold_together(q, moved, broad_geo.offsets, weight, geo=broad_geo)
    assert np.allclose(guarded, moved) and (CF.region_distances(broad_geo, guarded)[0][:, 1] > 0.0).all()


def test_upper_arm_samples_lie_on_the_upper_arms_clear_of_the_body_at_rest(broad_character, broad_geo):
    from r2et_blender.core import arm_samples

    c = broad_character
    upper = arm_samples.upper_arm_geometry(broad_geo, c.vertices, c.weights)
    assert upper.points.shape == (2, CF.POINTS_PER_REGION, 3) and upper.point_valid.all()
    assert upper.num_parts == broad_geo.num_parts                      # the target's own hulls
    for r, joint in enumerate(arm_samples.UPPER_ARMS):
        assert (upper.point_weights[r].argmax(axis=-1) == joint).all()
        assert (arm_samples.rest_distances(broad_geo, upper.points[r]) >= arm_samples.REST_CLEARANCE_M).all()
    assert arm_samples.upper_arm_geometry(None, c.vertices, c.weights) is None
    assert arm_samples.upper_arm_geometry(broad_geo, np.zeros((0, 3)), np.zeros((0, 22))) is None


def test_an_upper_arm_in_the_bodys_side_comes_out_by_the_shoulder_and_upper_arm(broad_character, broad_geo):
    from r2et_blender.core import arm_samples

    c = broad_character
    upper = arm_samples.upper_arm_geometry(broad_geo, c.vertices, c.weights)
    q = pose(6, left_fold=0.3, right_fold=HOVER)
    q[:, skeleton.JOINT_INDEX["LeftArm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], -1.6)   # pressed into the side
    before = CF.region_distances(upper, q)[0]
    assert (before[:, 0] < -0.025).all() and (arm_depth(broad_geo, q, 0) > -0.015).all()
    alone, _ = P.push_out(broad_geo, q, smoothing_frames=0)            # hands and forearms only: barely moves
    assert (CF.region_distances(upper, alone)[0][:, 0] < -0.015).all()
    out, report = P.push_out(broad_geo, q, smoothing_frames=0, upper=upper)
    after = CF.region_distances(upper, out)[0]
    assert (after[:, 0] > -0.003).all() and (after[:, 0] < 0.02).all()  # to the surface, not beyond
    assert report.pushed[:, 0].all()
    assert (arm_depth(broad_geo, out, 0) > -0.003).all()               # the forearm out as well
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in LEFT + list(skeleton.LIMB_JOINTS["right_arm"])]
    assert np.array_equal(out[:, others], q[:, others])
    turned = Q.angle_between(q[:, LEFT], out[:, LEFT])
    assert turned[:, 1].min() > 0.02 and turned[:, :2].max() < 0.6   # the shoulder and upper arm turned, a little


def test_retarget_takes_the_upper_arms_no_deeper_than_its_share_of_copys(broad_character, monkeypatch):
    """Through :func:`r2et_inference.retarget`, with :data:`push_out.UPPER_SHARE` at ½: both arms
    hang with their upper arms 1.6 cm in the broad body's side (Copy's pose, and the networks').
    The push takes them out to half of Copy's depth, holding the wrists (by the elbow and the
    shoulder: the hands move less than with ``KEEP_HANDS`` 0); without the upper-arm push
    (``r2et_no_upper``) neither moves. At the default share (1) Copy's depth is already allowed."""
    from r2et_blender.core import arm_samples

    target = broad_character.character()
    t = 12
    hanging = pose(t, left_fold=0.3, right_fold=0.3)
    motion = Motion(name="hanging", rotations=hanging, root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets)
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    upper = arm_samples.upper_arm_geometry(geo, target.vertices, target.weights)
    copy_depth = CF.region_distances(upper, hanging)[0]
    assert (copy_depth < -0.012).all()
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    nets = fixed_networks(hanging[0].astype(np.float32))
    default = r2et_inference.retarget(_Settings(True), motion, target, nets, phi)
    assert not default.info["push_out"].any()
    monkeypatch.setattr(P, "UPPER_SHARE", 0.5)
    res = r2et_inference.retarget(_Settings(True), motion, target, nets, phi)
    after = CF.region_distances(upper, res.info["q_shape"])[0]
    assert (after > 0.5 * copy_depth - 0.003).all() and (after < 0.005).all()
    assert res.info["push_out"].all()
    alone = r2et_inference.retarget(_Settings(True, upper=False), motion, target, nets, phi)
    assert np.allclose(CF.region_distances(upper, alone.info["q_shape"])[0], copy_depth, atol=1e-9)
    monkeypatch.setattr(P, "KEEP_HANDS", 0.0)
    swung = r2et_inference.retarget(_Settings(True), motion, target, nets, phi)
    assert (CF.region_distances(upper, swung.info["q_shape"])[0] > 0.5 * copy_depth - 0.003).all()
    wrists = [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]]

    def moved(q):
        return np.linalg.norm(kinematics.forward_kinematics(q, target.offsets)[1][:, wrists]
                              - kinematics.forward_kinematics(hanging, target.offsets)[1][:, wrists], axis=-1)

    assert (moved(res.info["q_shape"]) < 0.6 * moved(swung.info["q_shape"])).all()


def test_a_clap_in_the_body_is_pushed_out_as_one(broad_geo):
    """Hands together in front of the broad body's belly, sunk in it. Pushed each its own way
    they come apart; with ``together`` (the performer claps) both arms are solved as one system that keeps the wrists' offset, so they come out of the
    body still together; frames with weight 0 are pushed as before."""
    q, gap = sunk_clap(broad_geo, 6)
    assert (gap(q) < 0.02).all() and (CF.region_distances(broad_geo, q)[0][:, :2] < -0.005).all()
    apart, _ = P.push_out(broad_geo, q, smoothing_frames=0)
    weight = np.array([0.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    joined, report = P.push_out(broad_geo, q, smoothing_frames=0, together=weight)
    assert np.allclose(joined[[0, 5]], apart[[0, 5]], atol=1e-12)
    assert (gap(apart)[1:5] > gap(q)[1:5] + 0.01).all()
    # still together: the wrists' offset kept, the hands touching (the palms turn with the forearms;
    # the clap hold, after the push, gives them back their orientation)
    from r2et_blender.core import self_contacts as SC
    assert np.allclose(P.wrist_gap(joined, broad_geo.offsets)[1:5], P.wrist_gap(q, broad_geo.offsets)[1:5], atol=0.005)
    assert (gap(joined)[1:5] < SC.HAND_HAND_TOUCH_M).all()
    d = CF.region_distances(broad_geo, joined)[0][1:5]
    assert (d[:, :2] > -0.003).all() and (d[:, 2:] > -0.003).all()       # and out of the body
    assert report.pushed[1:5].all()


def test_the_wrists_jacobian_is_its_motion_under_each_joints_rotation(broad_geo):
    """The rows that hold a wrist (``keep_hands``, ``together``) use its Jacobian: against finite
    differences of forward kinematics on a random pose, for each joint of each arm's chain."""
    rng = np.random.default_rng(0)
    q = Q.normalize(Q.identity((1, 22)) + 0.3 * rng.standard_normal((1, 22, 4)))
    world, pos = kinematics.forward_kinematics(q, broad_geo.offsets, root_position=np.zeros((1, 3)))
    eps = 1e-6
    for k, (limb, _regions) in enumerate(P.ARMS):
        joints = list(skeleton.LIMB_JOINTS[limb])
        _jac, jw, wrist = P._arm_jacobians(k, world, pos, np.zeros((1, 1, 3)), np.zeros((1, 1), dtype=np.int64),
                                           np.zeros((1, 1)), np.ones((1, 3)))
        w = [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]][k]
        assert np.allclose(wrist, pos[:, w])
        for a, j in enumerate(joints):
            for c in range(3):
                moved = q.copy()
                moved[:, j] = Q.multiply(q[:, j], Q.from_axis_angle(np.eye(3)[c], np.array([eps])))
                p2 = kinematics.forward_kinematics(moved, broad_geo.offsets, root_position=np.zeros((1, 3)))[1]
                assert np.allclose((p2[0, w] - pos[0, w]) / eps, jw[0, :, 3 * a + c], atol=1e-5)


def test_the_hold_brings_apart_hands_together_where_the_performers_touch(broad_geo):
    """Where q^γ has the hands apart (a long-armed target) but the performer claps, the hold
    with the performer's wrist gap places the wrists that far apart, around their midpoint."""
    from r2et_blender.core import contact_transfer as CT

    t = 4
    chest = kinematics.rest_positions(broad_geo.offsets)[skeleton.JOINT_INDEX["Spine1"]] - broad_geo.offsets[0]
    q = CT.two_bone_ik(pose(t), broad_geo.offsets, 0, np.tile(chest + [0.12, -0.05, 0.3], (t, 1)))
    q = CT.two_bone_ik(q, broad_geo.offsets, 1, np.tile(chest + [-0.12, -0.05, 0.3], (t, 1)))
    wanted = np.tile([0.04, 0.0, 0.0], (t, 1))
    weight = np.array([0.0, 1.0, 1.0, 1.0])
    held = P.hold_together(q, q, broad_geo.offsets, weight, gap=wanted)
    assert np.array_equal(held[0], q[0])
    got = P.wrist_gap(held, broad_geo.offsets)
    assert np.allclose(got[1:], wanted[1:], atol=1e-6)
    mid = lambda r: kinematics.forward_kinematics(r, broad_geo.offsets, root_position=np.zeros((t, 3)))[1][  # noqa: E731
        :, [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]]].mean(axis=1)
    assert np.allclose(mid(held)[1:], mid(q)[1:], atol=1e-6)
    assert np.allclose(P.wrist_gap(q, broad_geo.offsets)[:, 0], 0.24, atol=1e-6)


def test_clasped_hands_that_touch_the_performers_body_rest_on_the_targets_together(broad_geo):
    """Hands together 12 cm in front of the broad body; the performer's clasped hands rest on its
    belly (``touch``). Held with the body given, both move along its normal until the nearer one
    is on the surface, the wrists' offset kept; without ``touch`` they stay where they were."""
    from r2et_blender.core import contact_transfer as CT

    t = 4
    chest = kinematics.rest_positions(broad_geo.offsets)[skeleton.JOINT_INDEX["Spine1"]] - broad_geo.offsets[0]
    q = CT.two_bone_ik(pose(t), broad_geo.offsets, 0, np.tile(chest + [0.03, -0.05, 0.3], (t, 1)))
    q = CT.two_bone_ik(q, broad_geo.offsets, 1, np.tile(chest + [-0.03, -0.05, 0.3], (t, 1)))
    d0 = CF.region_distances(broad_geo, q)[0][:, :2]
    assert (d0.min(axis=-1) > 0.08).all()
    weight = np.ones(t)
    touch = np.array([0.0, 1.0, 1.0, 1.0])
    held = P.hold_together(q, q, broad_geo.offsets, weight, geo=broad_geo, touch=touch)
    d = CF.region_distances(broad_geo, held)[0][:, :2]
    assert np.allclose(held[0], P.hold_together(q, q, broad_geo.offsets, weight, geo=broad_geo)[0])
    assert (np.abs(d[1:].min(axis=-1)) < 0.01).all()
    assert np.allclose(P.wrist_gap(held, broad_geo.offsets), P.wrist_gap(q, broad_geo.offsets), atol=1e-6)
