"""The contact step (core.contact_step): where the performer's hand touches the performer's
body, the target's hand is moved onto the target's body by its arm joints only; elsewhere, and
without a performer body, nothing changes."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from r2et_blender.core import contact_features as CF
from r2et_blender.core import contact_step as S
from r2et_blender.core import kinematics
from r2et_blender.core import quaternion as Q
from r2et_blender.core import skeleton
from r2et_blender.r2et import inference as r2et_inference
from r2et_blender.core.types import Motion
from test_contact_guard import pose

LEFT = list(skeleton.LIMB_JOINTS["left_arm"])
RIGHT = list(skeleton.LIMB_JOINTS["right_arm"])
HOVER = 0.9   # forearm fold (radians) that holds the hand about 6.5 cm in front of the broad body
SUNK = 2.5    # … about 4.5 cm inside it
TOUCH = 1.15  # … on its surface (within 1 cm)


def hand_distance(geo, q) -> np.ndarray:
    return CF.region_distances(geo, q, 2)[0]


def test_fixture_poses_mean_what_the_tests_say(broad_geo):
    assert (hand_distance(broad_geo, pose(1, left_fold=HOVER))[:, 0] > 0.05).all()
    assert (hand_distance(broad_geo, pose(1, left_fold=SUNK))[:, 0] < -0.04).all()
    assert (np.abs(hand_distance(broad_geo, pose(1, left_fold=TOUCH))[:, 0]) < 0.01).all()


def test_contact_weight():
    d = np.array([[0.0, 0.5], [0.02, np.inf], [0.03, -0.01], [0.04, np.nan]])
    s = S.contact_weight(d, smoothing_frames=0)
    assert np.allclose(s, [[1.0, 0.0], [1.0, 0.0], [0.5, 1.0], [0.0, 0.0]])
    smooth = S.contact_weight(np.r_[np.full(10, 0.5), np.zeros(10), np.full(10, 0.5)][:, None].repeat(2, 1))
    assert (smooth >= 0).all() and (smooth <= 1).all() and np.abs(np.diff(smooth[:, 0])).max() < 0.5
    assert (smooth[:5] == 0).all() and (smooth[-5:] == 0).all()


@pytest.mark.parametrize("fold", [HOVER, SUNK])
def test_a_touching_performer_rests_the_hand_on_the_body_with_its_arm_only(broad_geo, fold):
    t = 10
    q = pose(t, left_fold=fold, right_fold=HOVER)
    q[:, skeleton.JOINT_INDEX["LeftUpLeg"]] = Q.from_axis_angle([1.0, 0.0, 0.0], 0.2)
    keep = q.copy()
    source = np.tile([0.0, 0.5], (t, 1))          # the performer's left hand touches, the right does not
    out, report = S.contact_step(broad_geo, q, source)
    assert np.array_equal(q, keep)                # the input is not modified
    before, after = hand_distance(broad_geo, q)[:, 0], hand_distance(broad_geo, out)[:, 0]
    if fold == HOVER:   # a hand in front of the body comes onto it
        assert (after < 0.01).all() and (after > -0.01).all()
    else:               # a buried hand is lifted towards the surface (first-order steps, capped)
        assert (after > before + 0.01).all() and (after < 0.0).all()
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in LEFT]
    assert np.array_equal(out[:, others], q[:, others])   # right arm, legs, spine as they were
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    assert report.frames_stepped == t and (report.weight[:, 1] == 0).all()
    wrist = skeleton.JOINT_INDEX["LeftHand"]
    moved = np.linalg.norm(kinematics.forward_kinematics(out, broad_geo.offsets)[1][:, wrist]
                           - kinematics.forward_kinematics(q, broad_geo.offsets)[1][:, wrist], axis=-1)
    assert np.allclose(report.moved_m[:, 0], moved) and (report.moved_m[:, 1] == 0).all()


def test_the_step_gives_way_where_the_performers_hands_touch_each_other(broad_geo):
    """A clap against the body: each hand moved to the body on its own would pull the clap apart,
    so the step gives way by the clap's weight (the push-out and the clap hold move such hands)."""
    t = 4
    q = pose(t, left_fold=HOVER, right_fold=HOVER)
    source = np.zeros((t, 2))                       # both of the performer's hands on its body
    claps = np.array([0.0, 1.0, 1.0, 0.0])
    free, _ = S.contact_step(broad_geo, q, source, smoothing_frames=0)
    given, report = S.contact_step(broad_geo, q, source, smoothing_frames=0, claps=claps)
    assert np.allclose(given[1:3], q[1:3]) and (report.weight[1:3] == 0).all()
    assert np.allclose(given[[0, 3]], free[[0, 3]])
    assert not np.allclose(free[1:3], q[1:3])


def test_nothing_changes_without_the_performers_contact(broad_geo):
    q = pose(6, left_fold=HOVER, right_fold=HOVER)
    for geo, source in ((broad_geo, np.full((6, 2), 0.3)), (broad_geo, None), (None, np.zeros((6, 2)))):
        out, report = S.contact_step(geo, q, source)
        assert np.array_equal(out, q) and report.frames_stepped == 0
    with pytest.raises(ValueError, match="source distances"):
        S.contact_step(broad_geo, q, np.zeros((5, 2)))


def test_the_hand_eases_onto_the_body_and_off_it(broad_geo):
    t = 40
    q = pose(t, left_fold=HOVER)
    source = np.full((t, 2), 0.5)
    source[15:25, 0] = 0.0                        # the performer touches on frames 15–24
    out, report = S.contact_step(broad_geo, q, source)
    d = hand_distance(broad_geo, out)[:, 0]
    assert (np.abs(d[17:23]) < 0.01).all()
    reach = 2 * 5   # the weight's and then the added rotation's Gaussian (σ 1.5 frames, ±5 taps)
    assert np.array_equal(out[:15 - reach], q[:15 - reach]) and np.array_equal(out[25 + reach:], q[25 + reach:])
    assert not np.array_equal(out[15 - reach:25 + reach], q[15 - reach:25 + reach])
    wrist = kinematics.forward_kinematics(out, broad_geo.offsets)[1][:, skeleton.JOINT_INDEX["LeftHand"]]
    jumps = np.linalg.norm(np.diff(wrist, axis=0), axis=-1)
    assert jumps.max() < 0.5 * report.moved_m[:, 0].max()   # no pop from one frame to the next


class _Settings(r2et_inference.InferenceSettings):
    name = "fake_r2et"

    def __init__(self, contact_step: bool, fit_performer: bool = True):
        # the guard off: on this synthetic body's thick limbs a hand on the belly takes the
        # forearm's skin a little inside, which the guard then eases back (tests/test_contact_guard.py)
        self._set_inference(1.0, None, None, None, 16, r2et_inference.DEFAULT_SMOOTHING_S, {},
                            guard=False, contact_step=contact_step, checks=False, fit_performer=fit_performer)


def fixed_networks(frame_pose: np.ndarray) -> SimpleNamespace:
    """Stand-in networks for ``r2et_inference.retarget``: both modules answer ``frame_pose``
    (22, 4) on every frame, and the gate is 1."""
    def held(q):
        return np.broadcast_to(frame_pose, q.shape[:2] + frame_pose.shape).copy()

    return SimpleNamespace(skeleton=lambda q, g_a, g_b: held(q),
                           shape=lambda q_sem, g_b, p_a, p_b, contact: (held(q_sem), np.ones(q_sem.shape[:3])))


def test_retarget_steps_the_shape_result_where_the_performer_touches(broad_character):
    """Through :func:`r2et_inference.retarget`: the performer (the broad body itself) rests its
    left hand on its body; networks that hold the target's hand in front of it are corrected on
    q^{γ+φ} (and so in the result and the re-blend intermediates), q^γ stays the networks'."""
    target = broad_character.character()
    t = 20
    motion = Motion(name="touching", rotations=pose(t, left_fold=TOUCH), root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets, source=target)
    hover = pose(1, left_fold=HOVER)[0].astype(np.float32)

    forward = fixed_networks(hover)

    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    stepped = r2et_inference.retarget(_Settings(True), motion, target, forward, phi)
    assert (np.abs(hand_distance(geo, stepped.rotations)[:, 0]) < 0.01).all()
    assert np.allclose(stepped.rotations, stepped.info["q_shape"], atol=1e-12)
    assert (hand_distance(geo, stepped.info["q_sem"])[:, 0] > 0.05).all()
    assert np.allclose(stepped.info["contact_step"][:, 0], 1.0) and (stepped.info["contact_step"][:, 1] == 0).all()
    plain = r2et_inference.retarget(_Settings(False), motion, target, forward, phi)
    assert (hand_distance(geo, plain.rotations)[:, 0] > 0.05).all() and plain.info["contact_step"] is None
    # a motion without a performer body, no body fitted: the contact is unknown, nothing is stepped
    unknown = Motion(name="bvh", rotations=motion.rotations, root_positions=motion.root_positions, fps=30.0,
                     offsets=target.offsets)
    r = r2et_inference.retarget(_Settings(True, fit_performer=False), unknown, target, forward, phi)
    assert (hand_distance(geo, r.rotations)[:, 0] > 0.05).all() and r.info["contact_step"] is None
    assert r.info["performer_body"] is None and stepped.info["performer_body"] == "mesh"


class _Shipped(r2et_inference.InferenceSettings):
    """The shipped arrangement: the checks, the guard, the contact step and the push-out."""

    name = "fake_r2et_shipped"

    def __init__(self, push_out: bool = True):
        self._set_inference(1.0, None, None, None, 16, r2et_inference.DEFAULT_SMOOTHING_S, {},
                            guard=True, contact_step=True, checks=True, push_out=push_out, semantic_refine=False)


def test_with_the_push_out_the_step_comes_after_the_guard(broad_character, monkeypatch):
    """With the push-out the contact step runs after the contact guard, so the guard checks the
    networks' correction only (it eased back steps whose hand on the body took the forearm a
    little inside; the push-out takes such a forearm out instead), and the result keeps the
    touching hand within the benchmark's 2 cm of the body with its forearm out of it. Without
    the push-out the guard checks the step as before."""
    from r2et_blender.core import contact_guard

    calls = []
    real_step, real_guard = S.contact_step, contact_guard.guard_shape
    monkeypatch.setattr(S, "contact_step", lambda *a, **k: calls.append("step") or real_step(*a, **k))
    monkeypatch.setattr(contact_guard, "guard_shape", lambda *a, **k: calls.append("guard") or real_guard(*a, **k))
    target = broad_character.character()
    t = 20
    motion = Motion(name="touching", rotations=pose(t, left_fold=TOUCH), root_positions=np.tile(target.offsets[0], (t, 1)),
                    fps=30.0, offsets=target.offsets, source=target)
    forward = fixed_networks(pose(1, left_fold=HOVER)[0].astype(np.float32))
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    shipped = r2et_inference.retarget(_Shipped(), motion, target, forward, phi)
    assert calls[-2:] == ["guard", "step"]        # the skeleton check's guard comes first of all
    d = CF.region_distances(geo, shipped.info["q_shape"])[0]
    assert (d[:, 0] < 0.02).all() and (d[:, 0] > -0.003).all()      # the left hand on the body
    assert (d[:, 2] > -0.003).all()                                   # its forearm out of it
    assert (shipped.info["contact_step"][:, 0] > 0.99).all() and shipped.info["push_out"][:, 0].any()
    calls.clear()
    r2et_inference.retarget(_Shipped(push_out=False), motion, target, forward, phi)
    assert calls[-2:] == ["step", "guard"]


def test_summary_for_the_user():
    w = np.zeros((30, 2))
    assert S.summary(None) == "" and S.summary(w) == ""
    w[4:7, 0] = 0.5
    w[10, 1] = 1.0
    assert S.summary(w) == "contact step rested the hands on the body: left hand on 3 of 30 frames, right hand on 1 of 30 frames"
