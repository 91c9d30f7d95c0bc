"""Re-blending with settings that change over time (animated balance sliders) and the bones a
re-blend rewrites (r2et_blender.core.blend). bpy- and torch-free."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import blend as B
from r2et_blender.core import quaternion as Q
from r2et_blender.core import rig as R
from r2et_blender.core import skeleton as S
from r2et_blender.core.errors import R2ETError
from r2et_blender.core.types import CANONICAL_FROM_BLENDER, RetargetResult

J = S.NUM_JOINTS
IX = S.JOINT_INDEX


def intermediates(t: int = 12, seed: int = 0):
    rng = np.random.default_rng(seed)
    q_sem = Q.normalize(Q.identity((t, J)) + 0.3 * rng.normal(size=(t, J, 4)))
    q_sem[::3] *= -1.0  # both hemispheres
    q_shape = q_sem.copy()
    dq = Q.normalize(Q.identity((t, len(S.SHAPE_JOINTS))) + 0.4 * rng.normal(size=(t, len(S.SHAPE_JOINTS), 4)))
    q_shape[:, S.SHAPE_JOINTS] = -Q.multiply(q_sem[:, S.SHAPE_JOINTS], dq)  # other hemisphere on purpose
    w = rng.uniform(size=(t, J))
    return q_sem, q_shape, w


STATIC_SETTINGS = [
    (0.8, None, None),
    (0.3, 1.7, None),
    (1.0, {"LeftArm": 0.2, "RightForeArm": 2.0}, {"LeftArm": "fixed"}),
    (0.5, 0.4, "fixed"),
    (0.0, None, None),
]


@pytest.mark.parametrize("strength,weights,modes", STATIC_SETTINGS)
def test_static_settings_give_blend_numpy(strength, weights, modes):
    q_sem, q_shape, w = intermediates()
    ref = B.blend_numpy(q_sem, q_shape, w, strength, weights, modes)
    got = B.blend_numpy_per_frame(q_sem, q_shape, w, strength, weights, modes)
    assert np.array_equal(got, ref)
    # The same settings spelled out per frame.
    t = len(w)
    ws, fixed = B.blend_coefficients(weights, modes)
    got = B.blend_numpy_per_frame(q_sem, q_shape, w, np.full(t, strength), np.tile(ws, (t, 1)), np.tile(fixed, (t, 1)))
    assert np.abs(got - ref).max() < 1e-15


def test_each_frame_is_blend_numpy_with_that_frames_settings():
    q_sem, q_shape, w = intermediates(t=9, seed=1)
    t = len(w)
    rng = np.random.default_rng(2)
    strength = np.linspace(0.0, 1.0, t)
    weights = rng.uniform(0.0, 2.0, size=(t, J))
    fixed = rng.uniform(size=(t, J)) < 0.4
    got = B.blend_numpy_per_frame(q_sem, q_shape, w, strength, weights, fixed)
    modes_str = np.where(fixed, "fixed", "learned")
    assert np.array_equal(B.blend_numpy_per_frame(q_sem, q_shape, w, strength, weights, modes_str), got)
    for f in range(t):
        ref = B.blend_numpy(q_sem[f], q_shape[f], w[f], strength[f], weights[f], list(modes_str[f]))
        assert np.abs(got[f] - ref).max() < 1e-15, f
    assert np.allclose(np.linalg.norm(got, axis=-1), 1.0)


def test_factors_and_extremes():
    q_sem, q_shape, w = intermediates(t=5, seed=3)
    t = len(w)
    # fixed 0: semantics; fixed 1: shape (in q_sem's hemisphere); learned k = 0: semantics.
    assert np.allclose(B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, 0.0, "fixed"), q_sem, atol=1e-12)
    shape = B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, 1.0, "fixed")
    assert np.allclose(np.abs(np.sum(shape * q_shape, axis=-1)), 1.0, atol=1e-12)
    assert np.allclose(B.blend_numpy_per_frame(q_sem, q_shape, w, np.zeros(t)), q_sem, atol=1e-12)
    # t = clip(k·gain·w) for learned, clip(weight) for fixed, per frame.
    k = np.linspace(0.2, 1.0, t)
    gains = np.full((t, J), 3.0)  # k·gain·w above 1 is clipped
    f = B.blend_factors_per_frame(w, k, gains, np.zeros((t, J), bool))
    assert np.allclose(f, np.clip(k[:, None] * 3.0 * w, 0.0, 1.0))
    f = B.blend_factors_per_frame(w, k, np.full((t, J), -0.5), np.ones(J, bool))
    assert np.all(f == 0.0)


def test_balance_weights_pick_gain_or_fixed_weight():
    gain = np.array([[0.5, 1.5], [2.0, 0.0]])
    weight = np.array([[0.1, 0.9], [0.3, 0.7]])
    fixed = np.array([[True, False], [False, True]])
    assert np.array_equal(B.balance_weights(gain, weight, fixed), [[0.1, 1.5], [2.0, 0.7]])


def test_reblend_per_frame_and_errors():
    q_sem, q_shape, w = intermediates(t=6, seed=4)
    info = {"q_sem": q_sem, "q_shape": q_shape, "w": w, "strength": 0.6}
    assert np.array_equal(B.reblend_per_frame(info), B.reblend(info))
    res = RetargetResult("r2et", q_sem, np.zeros((6, 3)), 30.0, info=info)
    k = np.linspace(0, 1, 6)
    assert np.array_equal(B.reblend_per_frame(res, k), B.blend_numpy_per_frame(q_sem, q_shape, w, k))
    with pytest.raises(R2ETError, match="no R²ET intermediates"):
        B.reblend_per_frame({"q_sem": q_sem})
    with pytest.raises(R2ETError, match="strength per frame"):
        B.blend_numpy_per_frame(q_sem, q_shape, w, np.zeros(5))
    with pytest.raises(R2ETError, match="joint_weights per frame"):
        B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, np.zeros((5, J)))
    with pytest.raises(R2ETError, match="joint_modes per frame"):
        B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, None, np.full((6, 3), "fixed"))
    with pytest.raises(R2ETError, match="unknown blend mode"):
        B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, None, np.full((6, J), "locked"))
    with pytest.raises(R2ETError, match="as flags"):
        B.blend_numpy_per_frame(q_sem, q_shape, w, 0.8, None, np.zeros(3, bool))
    with pytest.raises(R2ETError, match="w must be"):
        B.blend_factors_per_frame(np.zeros(J))


# ----------------------------------------------------------------------------- bones a re-blend rewrites


def tpose_positions() -> np.ndarray:
    o = np.zeros((J, 3))
    o[0] = (0, 0.95, 0)
    o[1:6] = [(0, 0.10, 0), (0, 0.12, 0), (0, 0.12, 0), (0, 0.14, 0), (0, 0.10, 0)]
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        o[IX[side + "UpLeg"]] = (sx * 0.09, -0.05, 0)
        o[IX[side + "Leg"]] = (0, -0.42, 0)
        o[IX[side + "Foot"]] = (0, -0.40, 0)
        o[IX[side + "ToeBase"]] = (0, -0.06, 0.12)
        o[IX[side + "Shoulder"]] = (sx * 0.05, 0.10, 0)
        o[IX[side + "Arm"]] = (sx * 0.12, 0, 0)
        o[IX[side + "ForeArm"]] = (sx * 0.27, 0, 0)
        o[IX[side + "Hand"]] = (sx * 0.25, 0, 0)
    pos = np.zeros((J, 3))
    for j in range(J):
        pos[j] = o[j] + (pos[S.PARENTS[j]] if S.PARENTS[j] >= 0 else 0.0)
    return pos


def make_test_rig(drop=(), reparent=None, twist: bool = True):
    """A bpy-free rig: the 22 joints as bones (minus ``drop``, children re-parented up), a finger
    below the left hand, a twist bone between the left arm and forearm; ``reparent``:
    {bone: new parent bone} (another hierarchy than the canonical one)."""
    pos = {n: p for n, p in zip(S.JOINTS, tpose_positions())}
    parent = {n: (S.JOINTS[p] if p >= 0 else None) for n, p in zip(S.JOINTS, S.PARENTS)}
    names = [n for n in S.JOINTS if n not in drop]
    for n in names:
        while parent[n] in drop:
            parent[n] = parent[parent[n]]
    pos["LeftHandIndex1"], parent["LeftHandIndex1"] = pos["LeftHand"] + (0.08, 0, 0), "LeftHand"
    names.append("LeftHandIndex1")
    if twist:
        pos["LeftArmTwist"] = pos["LeftArm"] + (0.1, 0, 0)
        parent["LeftArmTwist"], parent["LeftForeArm"] = "LeftArm", "LeftArmTwist"
        names.insert(names.index("LeftForeArm"), "LeftArmTwist")
    parent.update(reparent or {})
    order: list[str] = []  # parents first
    while len(order) < len(names):
        for n in names:
            if n not in order and (parent[n] is None or parent[n] in order):
                order.append(n)
    mats = np.tile(np.eye(4), (len(order), 1, 1))
    canon = np.array([pos[n] for n in order])
    mats[:, :3, 3] = (np.c_[canon, np.ones(len(order))] @ np.linalg.inv(CANONICAL_FROM_BLENDER).T)[:, :3]
    parents = [order.index(parent[n]) if parent[n] is not None else -1 for n in order]
    return R.make_rig("test", order, parents, mats, CANONICAL_FROM_BLENDER, {n: n for n in S.JOINTS if n in order})


def _changed_bones(rig, extras) -> set[int]:
    """Bones whose written rotation changes when only the shape joints' rotations change."""
    rng = np.random.default_rng(7)
    t = 5
    rot = Q.normalize(Q.identity((t, J)) + 0.3 * rng.normal(size=(t, J, 4)))
    rot2 = rot.copy()
    rot2[:, S.SHAPE_JOINTS] = Q.normalize(rot2[:, S.SHAPE_JOINTS] + 0.3 * rng.normal(size=(t, len(S.SHAPE_JOINTS), 4)))
    a, _, _, written = R.pose_from_result(rig, rot, np.zeros((t, 3)), extras)
    b = R.pose_from_result(rig, rot2, np.zeros((t, 3)), extras)[0]
    same = np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0).max(axis=0) < 1e-12
    return {int(i) for i in np.flatnonzero(~same & written)}


@pytest.mark.parametrize("variant", ["canonical", "no_shoulders", "arm_under_neck", "hand_under_arm"])
def test_bones_moved_by_matches_the_key_writer_maths(variant):
    kw = {
        "canonical": {},
        "no_shoulders": {"drop": ("LeftShoulder", "RightShoulder", "Spine1")},
        "arm_under_neck": {"reparent": {"RightArm": "Neck"}},
        "hand_under_arm": {"reparent": {"RightHand": "RightArm"}, "twist": False},
    }[variant]
    rig = make_test_rig(**kw)
    rng = np.random.default_rng(8)
    extras = {"leftarmtwist": Q.normalize(Q.identity((5,)) + 0.2 * rng.normal(size=(5, 4))),
              "lefthandindex1": Q.normalize(Q.identity((5,)) + 0.2 * rng.normal(size=(5, 4)))}
    moved = B.bones_moved_by(rig)
    assert set(moved) == _changed_bones(rig, extras)
    names = {rig.bone_names[b] for b in moved}
    present_shape = {S.JOINTS[j] for j in S.SHAPE_JOINTS if rig.joint_bones[j] >= 0}
    extra = {"hand_under_arm": {"RightHand"}}.get(variant, set())
    assert names == present_shape | extra

    # Posing only the closure gives these bones the same rotations as the whole rig.
    keep = B.bone_closure(rig, moved)
    assert keep == sorted(keep) and int(rig.joint_bones[0]) in keep
    sub = B.sub_rig(rig, keep)
    t = 5
    rot = Q.normalize(Q.identity((t, J)) + 0.3 * rng.normal(size=(t, J, 4)))
    full = R.pose_from_result(rig, rot, np.zeros((t, 3)), extras)[0]
    part = R.pose_from_result(sub, rot, np.zeros((t, 3)), extras)[0]
    assert np.abs(full[:, keep] - part).max() < 1e-12
    assert sub.bone_names == [rig.bone_names[b] for b in keep]
    with pytest.raises(R2ETError, match="parents"):
        B.sub_rig(rig, moved)  # not closed under parents


@pytest.mark.parametrize("variant", ["plain", "twist_at_rest", "twist_extra", "no_shoulders", "arm_under_neck",
                                     "hand_under_arm"])
def test_limb_basis_matches_pose_from_result(variant):
    """The re-blend's shortcut (each limb bone's basis from its own joint's local rotation) gives
    pose_from_result's basis where it applies (a twist bone between arm and forearm at its rest
    or with a rotation of its own included), and declines where a bone's nearest mapped
    ancestor is not its joint's skeleton parent (a missing shoulder, another hierarchy)."""
    from r2et_blender.core import limb_basis as L

    kw = {
        "plain": {"twist": False}, "twist_at_rest": {}, "twist_extra": {},
        "no_shoulders": {"drop": ("LeftShoulder", "RightShoulder", "Spine1")},
        "arm_under_neck": {"reparent": {"RightArm": "Neck"}},
        "hand_under_arm": {"reparent": {"RightHand": "RightArm"}, "twist": False},
    }[variant]
    rig = make_test_rig(**kw)
    moved = B.bones_moved_by(rig)
    rng = np.random.default_rng(9)
    t = 6
    extras = {"lefthandindex1": Q.normalize(Q.identity((t,)) + 0.2 * rng.normal(size=(t, 4)))}
    if variant == "twist_extra":
        extras["leftarmtwist"] = Q.normalize(Q.identity((t,)) + 0.2 * rng.normal(size=(t, 4)))
    factors = L.limb_basis(rig, moved, extras)
    if variant in ("no_shoulders", "arm_under_neck", "hand_under_arm"):
        assert factors is None
        return
    assert factors is not None and bool(factors.left) == (variant == "twist_extra")
    rot = Q.normalize(Q.identity((t, J)) + 0.3 * rng.normal(size=(t, J, 4)))
    full = R.pose_from_result(rig, rot, np.zeros((t, 3)), extras)[0][:, moved]
    fast = factors.basis(rot[:, factors.joints]).transpose(1, 0, 2)
    assert np.abs(fast - full).max() < 1e-12
    some = [1, 4, 2]
    part = factors.subset(some).basis(rot[:, factors.joints[some]])
    assert np.abs(part - fast.transpose(1, 0, 2)[some]).max() < 1e-15
    # The per-joint blend gives the full blend's columns.
    q_shape = Q.normalize(rot + 0.2 * rng.normal(size=rot.shape))
    w = rng.uniform(size=(t, J))
    k, weights, fixed = rng.uniform(size=t), rng.uniform(0, 2, size=(t, J)), rng.uniform(size=(t, J)) < 0.3
    part = B.blend_joints_per_frame(rot, q_shape, w, k, weights, fixed, factors.joints)
    assert np.array_equal(part, B.blend_numpy_per_frame(rot, q_shape, w, k, weights, fixed)[:, factors.joints])
