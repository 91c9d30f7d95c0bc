"""The contact guard (core.contact_guard): a shape correction that buries an arm deeper than q^γ
is scaled back on that arm only; corrections that push out or leave the body alone pass as they
are."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from r2et_blender.core import contact_features as CF
from r2et_blender.core import contact_guard as G
from r2et_blender.core import quaternion as Q
from r2et_blender.core import r2et_inference
from r2et_blender.core import skeleton
from r2et_blender.core.types import Motion

J = skeleton.JOINT_INDEX
LEFT = list(skeleton.LIMB_JOINTS["left_arm"])
RIGHT = list(skeleton.LIMB_JOINTS["right_arm"])


def pose(t: int, left_fold: float = 0.0, right_fold: float = 0.0, right_raise: float = 0.0) -> np.ndarray:
    """(t, 22, 4): arms hanging at the sides, each forearm swung across the torso by the given
    angle (radians; 0 = straight down, 2.5 = the hand 4.5 cm inside the broad body);
    ``right_raise`` lifts the right arm sideways."""
    q = Q.identity((t, skeleton.NUM_JOINTS))
    for side, sign, fold in (("Left", 1.0, left_fold), ("Right", -1.0, right_fold)):
        q[:, J[f"{side}Arm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], -1.2 * sign)
        q[:, J[f"{side}ForeArm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], -fold * sign)
    if right_raise:
        q[:, J["RightArm"]] = Q.multiply(Q.from_axis_angle([0.0, 0.0, 1.0], -right_raise), q[:, J["RightArm"]])
    return q


def depth(broad_geo, q, arm: str) -> np.ndarray:
    d = CF.region_distances(broad_geo, q)[0]
    return np.minimum(d[:, list(G.ARM_REGIONS[arm])].min(axis=-1), 0.0)


def no_deeper(broad_geo, q, q_ref, arm: str) -> bool:
    """Every region of ``arm`` under ``q`` no deeper than the guard allows after ``q_ref``."""
    regions = list(G.ARM_REGIONS[arm])
    d = CF.region_distances(broad_geo, q)[0][:, regions]
    allowed = G.allowed_depth(CF.region_distances(broad_geo, q_ref)[0])[:, regions]
    return bool((np.minimum(d, 0.0) >= allowed - 1e-6).all())


def test_allowed_depth():
    # regions: left hand, right hand, left forearm, right forearm; a hand may rest 3 cm inside,
    # and nothing may go more than 0.5 cm deeper than under q^γ
    assert CF.REGIONS == ("left_hand", "right_hand", "left_forearm", "right_forearm")
    assert np.allclose(G.allowed_depth(np.zeros((1, 4))), [[-0.03, -0.03, -0.005, -0.005]])
    assert np.allclose(G.allowed_depth(np.array([[-0.05, 0.02, -0.01, 0.10]])), [[-0.055, -0.03, -0.015, -0.005]])
    assert np.allclose(G.allowed_depth(np.zeros(4), tolerance=0.01, rest=(0.0, 0.02)), [-0.01, -0.01, -0.02, -0.02])


def test_fixture_poses_mean_what_the_tests_say(broad_geo):
    assert (depth(broad_geo, pose(1), "left_arm") == 0.0).all()                     # hanging: outside
    assert (depth(broad_geo, pose(1, left_fold=2.5), "left_arm") < -0.02).all()     # folded: well inside


def test_burying_correction_is_scaled_back_on_its_arm_only(broad_geo):
    t = 12
    q_sem = pose(t)
    q_shape = pose(t, left_fold=2.5, right_raise=0.3)   # left arm into the torso, right arm out
    q_shape[:, J["LeftUpLeg"]] = Q.from_axis_angle([1.0, 0.0, 0.0], 0.2)
    out, report = G.guard_shape(broad_geo, q_sem, q_shape)
    assert report.frames_checked == t and report.frames_scaled == t
    assert (report.scale[:, 0] < 1.0).all() and (report.scale[:, 1] == 1.0).all()
    assert no_deeper(broad_geo, out, q_sem, "left_arm") and not no_deeper(broad_geo, q_shape, q_sem, "left_arm")
    # the other arm, the legs and the spine keep the network's output exactly
    keep = [j for j in range(skeleton.NUM_JOINTS) if j not in LEFT]
    assert np.array_equal(out[:, keep], q_shape[:, keep])
    # what is kept of the left arm's correction lies between q^γ and the network's q^{γ+φ}
    moved = Q.angle_between(q_sem[:, LEFT], out[:, LEFT])
    full = Q.angle_between(q_sem[:, LEFT], q_shape[:, LEFT])
    assert (moved <= full + 1e-9).all()
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)


def test_corrections_that_push_out_or_stay_clear_pass_unchanged(broad_geo):
    t = 6
    inside = pose(t, left_fold=2.5, right_fold=2.5)
    out_of_body = pose(t, left_fold=0.4, right_fold=0.4)
    q, report = G.guard_shape(broad_geo, inside, out_of_body)       # the correction lifts both arms out
    assert np.array_equal(q, out_of_body) and report.frames_checked == 0
    clear = pose(t, right_raise=0.5)
    q, report = G.guard_shape(broad_geo, pose(t), clear)            # far from the body both ways
    assert np.array_equal(q, clear) and (report.scale == 1.0).all()
    # a correction that goes a little deeper, within the tolerance, passes too
    q_sem = pose(t, left_fold=2.0)
    regions = list(G.ARM_REGIONS["left_arm"])
    d_sem = CF.region_distances(broad_geo, q_sem[:1])[0][0, regions]
    assert (d_sem < 0).all()

    def within(fold):  # every left region deeper than under q^γ, by less than half the tolerance
        d = CF.region_distances(broad_geo, pose(1, left_fold=fold))[0][0, regions]
        return (d < d_sem).any() and (d > d_sem - G.DEFAULT_TOLERANCE_M / 2).all()

    deeper = [f for f in np.linspace(2.0, 2.3, 61) if within(f)]
    assert deeper
    slightly = pose(t, left_fold=deeper[-1])
    q, report = G.guard_shape(broad_geo, q_sem, slightly)
    assert np.array_equal(q, slightly)


def test_scales_ease_in_and_out_over_neighbouring_frames(broad_geo):
    t = 30
    q_sem = pose(t)
    q_shape = pose(t)
    q_shape[12:15] = pose(3, left_fold=2.5)                   # three frames bury the left arm
    out, report = G.guard_shape(broad_geo, q_sem, q_shape)
    s = report.scale[:, 0]
    assert report.frames_checked == 3
    assert (s[12:15] < 0.5).all()
    reach = 3 * G.DEFAULT_SPREAD_FRAMES   # the minimum over ±spread, then the Gaussian's ±3σ (σ = spread / 2)
    assert (s[:12 - reach] == 1.0).all() and (s[15 + reach:] == 1.0).all()
    assert np.abs(np.diff(s)).max() < 0.5                     # no pop from one frame to the next
    assert np.array_equal(out[:5], q_shape[:5]) and np.array_equal(out[-5:], q_shape[-5:])


def test_nothing_to_check_returns_the_input(broad_geo):
    q_sem, q_shape = pose(4), pose(4, left_fold=2.5)
    q, report = G.guard_shape(None, q_sem, q_shape)
    assert q is not None and np.array_equal(q, q_shape) and report.frames_checked == 0
    q, report = G.guard_shape(broad_geo, q_sem[:0], q_shape[:0])
    assert q.shape == (0, skeleton.NUM_JOINTS, 4)
    # known distances under q^γ give the same answer as measured ones
    a, _ = G.guard_shape(broad_geo, q_sem, q_shape)
    b, _ = G.guard_shape(broad_geo, q_sem, q_shape, dist_sem=CF.region_distances(broad_geo, q_sem)[0])
    assert np.array_equal(a, b)


class _Settings(r2et_inference.InferenceSettings):
    name = "fake_r2et"

    def __init__(self, guard: bool):
        # the do-no-harm checks off: these networks are stand-ins whose output has no semantic reason
        self._set_inference(1.0, None, None, None, 8, r2et_inference.DEFAULT_SMOOTHING_S, {}, guard=guard,
                            checks=False)


def test_retarget_guards_what_the_networks_return(broad_character):
    """Through :func:`r2et_inference.retarget`: networks whose shape module buries the left
    forearm on every frame; with the guard the result (strength 1, gate 1) keeps the arm out and
    the re-blend intermediates hold the guarded q^{γ+φ}; without it the arm stays buried."""
    target = broad_character.character()
    t = 20
    motion = Motion(name="hanging", rotations=pose(t), root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets)
    buried = pose(1, left_fold=2.5)[0].astype(np.float32)

    def shape(q_sem, g_b, p_a, p_b, contact):
        n = q_sem.shape[1]
        return np.broadcast_to(buried, (1, n) + buried.shape).copy(), np.ones((1, n, skeleton.NUM_JOINTS))

    forward = SimpleNamespace(skeleton=lambda q, g_a, g_b: q, shape=shape)

    broad_geo = CF.geometry(target.offsets, target.vertices, target.weights)
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    guarded = r2et_inference.retarget(_Settings(True), motion, target, forward, phi)
    assert no_deeper(broad_geo, guarded.rotations, motion.rotations, "left_arm")
    assert np.allclose(guarded.rotations, guarded.info["q_shape"], atol=1e-12)
    assert (guarded.info["guard_scale"][:, 0] < 1.0).all() and (guarded.info["guard_scale"][:, 1] == 1.0).all()
    plain = r2et_inference.retarget(_Settings(False), motion, target, forward, phi)
    assert (depth(broad_geo, plain.rotations, "left_arm") < -0.02).all() and plain.info["guard_scale"] is None


def test_summary_for_the_user():
    scale = np.ones((30, 2))
    assert G.summary(None) == "" and G.summary(scale) == ""
    scale[4:7, 0] = 0.5
    scale[10, 1] = 0.0
    assert G.summary(scale) == ("contact guard eased the shape correction: left arm on 3 of 30 frames, "
                                "right arm on 1 of 30 frames")


def test_only_frames_whose_arm_chain_moved_are_measured(broad_geo, monkeypatch):
    """The guard measures a frame only where the correction moved a joint that moves an arm's
    regions (a leg's correction does not), and gives the same result as measuring every frame."""
    t = 10
    q_sem = pose(t)
    q_shape = q_sem.copy()
    q_shape[5:] = pose(5, left_fold=2.5)                                 # buried on frames 5–9
    q_shape[:, J["LeftUpLeg"]] = Q.from_axis_angle([1.0, 0.0, 0.0], 0.2)   # legs moved everywhere
    moved = G.moved_arms(broad_geo, q_sem, q_shape)
    assert moved[5:, 0].all() and not moved[:5].any() and not moved[:, 1].any()
    assert J["LeftUpLeg"] not in G.arm_chain_joints(broad_geo)[0] and J["LeftForeArm"] in G.arm_chain_joints(broad_geo)[0]
    measured = []
    real = CF.region_distances

    def counting(geo, q, regions=None):
        measured.append(len(q))
        return real(geo, q, regions)

    monkeypatch.setattr(CF, "region_distances", counting)
    out, report = G.guard_shape(broad_geo, q_sem, q_shape, spread_frames=0)
    assert measured[1] == 5 and report.frames_checked == 5                 # [0]: q^γ's distances
    assert (report.scale[:5] == 1.0).all() and (report.scale[5:, 0] < 1.0).all()
    assert no_deeper(broad_geo, out, q_sem, "left_arm")
