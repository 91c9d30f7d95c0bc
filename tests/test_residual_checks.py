"""Do no harm (core/residual_checks.py): a skeleton residual is kept only where it lowers the
semantic loss, legs and root keep Copy where a foot is planted, the shape residual acts only near
or inside the body or on a contact and moves an arm only as far as it needs to; and through
``r2et_inference.retarget``, no arm ends deeper in the body than Copy had it."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from r2et_blender.core import contact_features as CF
from r2et_blender.core import kinematics, r2et_inference
from r2et_blender.core import quaternion as Q
from r2et_blender.core import residual_checks as RC
from r2et_blender.core import skeleton
from r2et_blender.core.semantic_inputs import semantic_inputs, semantic_loss, TORQUE_SCALE
from r2et_blender.core.types import Motion
from r2et_blender.training.synthetic import synthetic_offsets

from test_contact_guard import depth, pose

J = skeleton.JOINT_INDEX
LEFT_ARM = list(RC.GROUPS["left_arm"])


def _loss(q, off_src, off_tgt):
    z = np.zeros((len(q), 3))
    return semantic_loss(kinematics.forward_kinematics(q, off_tgt, root_position=z)[1],
                         kinematics.forward_kinematics(q, off_src, root_position=z)[1])


def _waving(t: int = 12) -> np.ndarray:
    """Arms down, the left arm raised to the side and bent up (a wave)."""
    q = pose(t)
    q[:, J["LeftArm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], np.full(t, 0.3))
    q[:, J["LeftForeArm"]] = Q.from_axis_angle([0.0, 0.0, 1.0], np.linspace(1.0, 1.6, t))
    return q


def _along_torque(q_copy, src, tgt, alpha: float, joints=tuple(LEFT_ARM[:3])) -> np.ndarray:
    """q_copy with ``joints`` (default: the left arm's) turned by −alpha × the semantic loss's
    gradient (the torque of the semantic inputs): alpha > 0 descends the loss, alpha < 0 climbs it."""
    torque = semantic_inputs(q_copy, src, tgt)[..., :3] / TORQUE_SCALE
    q = q_copy.copy()
    for j in joints:
        step = -alpha * torque[:, j]
        q[:, j] = Q.multiply(q_copy[:, j], Q.from_axis_angle(step, np.linalg.norm(step, axis=-1)))
    return q


SRC, TGT = synthetic_offsets(), synthetic_offsets(scale=1.1, arm=1.35)


def test_a_residual_that_worsens_the_meaning_is_dropped():
    """A residual that raises the semantic loss (up its gradient) leaves the arm as Copy has it;
    the untouched groups are unchanged."""
    q_copy = _waving()
    q_sem = _along_torque(q_copy, SRC, TGT, -40.0)
    assert (_loss(q_sem, SRC, TGT) > _loss(q_copy, SRC, TGT)).all()
    q, choice = RC.select_skeleton_residual(q_copy, q_sem, SRC, TGT)
    assert np.allclose(q, q_copy, atol=1e-9)
    assert choice.frames_kept("left_arm") == 0
    assert (choice.loss <= choice.loss_copy + 1e-12).all()


def test_a_residual_that_restores_the_meaning_is_kept():
    """A residual down the semantic loss's gradient that lowers it by more than MIN_GAIN is kept."""
    q_copy = _waving()
    l_copy = _loss(q_copy, SRC, TGT)
    alpha = max((a for a in (10.0, 20.0, 40.0, 80.0, 160.0)),
                key=lambda a: -(_loss(_along_torque(q_copy, SRC, TGT, a), SRC, TGT) / l_copy).max())
    q_sem = _along_torque(q_copy, SRC, TGT, alpha)
    assert (_loss(q_sem, SRC, TGT) < (1.0 - 2 * RC.MIN_GAIN) * l_copy).all()
    q, choice = RC.select_skeleton_residual(q_copy, q_sem, SRC, TGT)
    assert choice.frames_kept("left_arm") == len(q_copy)
    assert (choice.loss < (1.0 - RC.MIN_GAIN) * l_copy).all()
    assert np.degrees(Q.angle_between(q[:, LEFT_ARM], q_copy[:, LEFT_ARM])).max() > 1.0


def test_planted_feet_keep_legs_and_root_as_copy():
    """Where a foot is planted, the network's leg and root residuals are dropped (even if they
    lower the semantic loss); the feet stay where Copy puts them."""
    src, tgt = synthetic_offsets(), synthetic_offsets(scale=1.1, leg=1.3)
    t = 10
    q_copy = pose(t)
    q_sem = q_copy.copy()
    bend = Q.from_axis_angle([1.0, 0.0, 0.0], np.full(t, 0.4))
    for j in (0, J["LeftUpLeg"], J["RightLeg"]):
        q_sem[:, j] = Q.multiply(q_sem[:, j], bend)
    planted = np.ones((t, 2), dtype=bool)
    q, _ = RC.select_skeleton_residual(q_copy, q_sem, src, tgt, planted)
    for group in ("left_leg", "right_leg", "root"):
        assert np.allclose(q[:, list(RC.GROUPS[group])], q_copy[:, list(RC.GROUPS[group])], atol=1e-9)


def test_planted_feet_detection():
    """A foot on the floor and still is planted; lifted or sliding fast, it is not."""
    t, fps = 30, 30.0
    off = synthetic_offsets()
    pos = np.tile(kinematics.rest_positions(off), (t, 1, 1))
    pos[10:20, [J["RightFoot"], J["RightToeBase"]], 1] += 0.15            # right foot lifted
    pos[:, [J["LeftFoot"], J["LeftToeBase"]], 2] += np.where(np.arange(t) >= 20, 0.1, 0.0)[:, None] * np.arange(t)[:, None]  # left slides fast late
    planted = RC.planted_feet(pos, fps)
    assert planted[:19, 0].all() and not planted[22:, 0].any()
    assert planted[:9, 1].all() and not planted[10:20, 1].any() and planted[21:, 1].all()


def test_shape_reason():
    t = 40
    far = np.full((t, 4), 0.2)
    reason = RC.shape_reason(far, far, None, None)
    assert (reason[:, list(skeleton.LIMB_JOINTS["left_arm"])] == 0).all()      # far from the body
    assert (reason[:, list(skeleton.LIMB_JOINTS["left_leg"])] == 1).all()      # no planted foot
    inside = far.copy()
    inside[15:20, 2] = -0.01                                                    # left forearm in the body
    reason = RC.shape_reason(far, inside, None, None)
    left = reason[:, J["LeftArm"]]
    assert (left[15:20] == 1).all() and left[0] == 0 and left[-1] == 0 and (left[13:22] > 0).all()
    assert (reason[:, J["RightArm"]] == 0).all()
    touching = np.full((t, 2), 0.5)
    touching[30:, 1] = 0.0                                                      # the performer's right hand on its body
    assert (RC.shape_reason(far, far, touching, None)[32:, J["RightForeArm"]] == 1).all()
    planted = np.zeros((t, 2), dtype=bool)
    planted[:, 0] = True
    assert (RC.shape_reason(far, far, None, planted)[:, J["LeftUpLeg"]] == 0).all()


def test_minimal_shape_moves_an_arm_only_out_to_the_surface(broad_geo):
    """q^γ buries the left forearm; the network's residual takes the arm far out to the side.
    The minimal share brings it to the body's surface and no farther than it has to."""
    t = 6
    q_sem = pose(t, left_fold=2.5)
    q_shape = pose(t, left_fold=0.0)
    assert (depth(broad_geo, q_sem, "left_arm") < -0.02).all()
    q, share = RC.minimal_shape(broad_geo, q_sem, q_shape)
    assert (share[:, 0] < 1.0).all() and (share[:, 1] == 1.0).all()
    d = CF.region_distances(broad_geo, q)[0]
    assert (d[:, [0, 2]] >= -RC.MINIMAL_TOLERANCE_M - 1e-9).all()
    full = CF.region_distances(broad_geo, q_shape)[0]
    assert (d[:, [0, 2]].min(axis=-1) < full[:, [0, 2]].min(axis=-1)).all()


class _Settings(r2et_inference.InferenceSettings):
    name = "fake_r2et"

    def __init__(self, checks: bool):
        self._set_inference(1.0, None, None, None, 8, 0.0, {}, guard=True, contact_step=False, checks=checks)


def test_no_arm_ends_deeper_than_copy(broad_character):
    """Networks whose skeleton-aware module sinks the left forearm into the body (where Copy has
    it hanging outside) and whose shape module leaves it there: with the checks the result keeps
    the arm out of the body as Copy has it; without them it stays buried."""
    target = broad_character.character()
    t = 16
    motion = Motion(name="hanging", rotations=pose(t), root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets)
    buried = pose(1, left_fold=2.5)[0]

    def sink(q):
        return np.broadcast_to(buried, q.shape[:2] + buried.shape).astype(np.float32)

    nets = SimpleNamespace(skeleton=lambda q, g_a, g_b: sink(q),
                           shape=lambda q_sem, g_b, p_a, p_b, contact: (np.array(q_sem), np.ones(q_sem.shape[:3])))
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    checked = r2et_inference.retarget(_Settings(True), motion, target, nets, phi)
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    assert (depth(geo, checked.rotations, "left_arm") > -0.006).all()
    assert checked.info["copy_guard_scale"] is not None
    plain = r2et_inference.retarget(_Settings(False), motion, target, nets, phi)
    assert (depth(geo, plain.rotations, "left_arm") < -0.02).all()
    assert RC.summary(checked.info["skeleton_scale"], checked.info["copy_guard_scale"], checked.info["planted"])
    assert RC.summary(None) == ""


REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wave_results(bandai_clip):
    """A real Bandai Namco clip (a wave) read from its BVH onto the bundled average-build man, with
    Copy and the default R²ET (the numpy backend: what stock Blender runs)."""
    from r2et_blender.bench import cli
    from r2et_blender.core.methods import get_method, set_backend

    motion = cli.load_file_motions([bandai_clip("dataset-1_bye_feminine_001.bvh")])[0].motion
    character = cli.load_file_characters([REPO / "assets" / "characters" / "average_man.glb"])[0].character
    set_backend("numpy")
    try:
        r2et = get_method("r2et").retarget(motion, character)
    finally:
        set_backend("auto")
    return character, get_method("copy").retarget(motion, character), r2et


def test_wave_keeps_the_hand_where_copy_has_it(wave_results):
    """The issue's case: the waving hand stays at the face (within 5 cm of Copy's height on every
    frame), and head, neck and spine keep Copy's directions (median within 2°)."""
    from r2et_blender.core.harm_metrics import torso_change_deg

    character, copy, r2et = wave_results

    def hands(result):
        pos = kinematics.forward_kinematics(result.rotations, character.offsets, root_position=result.root_positions)[1]
        return pos[:, [J["LeftHand"], J["RightHand"]], 1]

    h_copy, h_r2et = hands(copy), hands(r2et)
    waving = int(np.argmax(h_copy.max(axis=0)))
    assert h_copy[:, waving].max() > 1.3  # the clip waves at head height on this 1.7 m man
    assert np.abs(h_r2et - h_copy).max() < 0.05, np.abs(h_r2et - h_copy).max(axis=0)
    assert np.median(torso_change_deg(r2et.rotations, copy.rotations)) <= 2.0


@pytest.mark.parametrize("group", [g for g in RC.GROUPS if g != "root"])
def test_incremental_semantic_trials_equal_the_whole_loss(group):
    """The trials' loss from the changed distances only equals the semantic loss of the whole
    pose (forward kinematics and the full matrix), for every joint group."""
    rng = np.random.default_rng(7)
    offsets_src, offsets_tgt = synthetic_offsets(), synthetic_offsets(scale=0.9, arm=1.3)
    t = 9
    q_src = Q.normalize(rng.normal(size=(t, skeleton.NUM_JOINTS, 4)) * [4, 1, 1, 1])
    base = Q.normalize(q_src + 0.1 * rng.normal(size=q_src.shape))
    zero = np.zeros((t, 3))
    pos_src = kinematics.forward_kinematics(q_src, offsets_src, root_position=zero)[1]
    trials = RC._SemanticTrials(pos_src, offsets_tgt, base)
    pos_base = kinematics.forward_kinematics(base, offsets_tgt, root_position=zero)[1]
    np.testing.assert_allclose(trials.loss(), semantic_loss(pos_base, pos_src), rtol=1e-4)
    joints = RC.GROUPS[group]
    q_joints = Q.normalize(rng.normal(size=(3, t, len(joints), 4)))
    q_full = np.repeat(base[None], 3, axis=0)
    q_full[:, :, list(joints)] = q_joints
    pos = kinematics.forward_kinematics(q_full, offsets_tgt, root_position=np.zeros((3, t, 3)))[1]
    np.testing.assert_allclose(trials.trials(joints, q_joints), semantic_loss(pos, pos_src[None]), rtol=1e-4)


def test_the_torso_needs_a_larger_reason(monkeypatch):
    """A torso residual that lowers the semantic loss by more than MIN_GAIN but less than the
    torso's GROUP_MIN_GAIN keeps the spine, neck and head as Copy has them; the same residual
    passes the arms' threshold."""
    q_copy = _waving()
    l_copy = _loss(q_copy, SRC, TGT)
    torso = list(RC.GROUPS["torso"])

    z = np.zeros((len(q_copy), 3))
    pos_src = kinematics.forward_kinematics(q_copy, SRC, root_position=z)[1]

    def best_gain(q_sem):  # (T,) the largest share of Copy's loss any tried share removes
        share = np.zeros(q_copy.shape[:2])
        gains = []
        for s in RC.SCALES:
            share[:, torso] = s
            pos = kinematics.forward_kinematics(RC.scale_residual(q_copy, q_sem, share), TGT, root_position=z)[1]
            gains.append(1.0 - semantic_loss(pos, pos_src) / l_copy)
        return np.max(gains, axis=0)

    alphas = [a for a in np.geomspace(0.5, 200.0, 24)
              if 2 * RC.MIN_GAIN < best_gain(_along_torque(q_copy, SRC, TGT, a, torso)).min()
              and best_gain(_along_torque(q_copy, SRC, TGT, a, torso)).max() < 0.8 * RC.GROUP_MIN_GAIN["torso"]]
    assert alphas
    q_sem = _along_torque(q_copy, SRC, TGT, alphas[0], torso)
    q, choice = RC.select_skeleton_residual(q_copy, q_sem, SRC, TGT)
    assert choice.frames_kept("torso") == 0
    np.testing.assert_allclose(q[:, torso], q_copy[:, torso], atol=1e-9)
    monkeypatch.setattr(RC, "GROUP_MIN_GAIN", {})
    assert RC.select_skeleton_residual(q_copy, q_sem, SRC, TGT)[1].frames_kept("torso") == len(q_copy)
