"""The foot-plant pass (core/foot_plant.py): a planted foot's toe held in place, heights kept,
eased in and out, nothing else moved, and the same whatever the place and facing."""
from __future__ import annotations

import numpy as np

from r2et_blender.core import foot_plant as FP
from r2et_blender.core import kinematics, skeleton
from r2et_blender.core import quaternion as Q

J = skeleton.JOINT_INDEX
T = 60
FPS = 30.0
PLANT = slice(15, 45)


def skating(offsets, speed=0.005, yaw=0.0, place=(0.0, 0.0, 0.0)):
    """Knees bent 25°, the root gliding ``speed`` per frame forward (+Z, turned by ``yaw``):
    both toes slide with it. Returns (rotations, root positions, planted: the left foot on
    frames 15–44)."""
    q = Q.identity((T, skeleton.NUM_JOINTS))
    for hip, knee in ((J["LeftUpLeg"], J["LeftLeg"]), (J["RightUpLeg"], J["RightLeg"])):
        q[:, hip] = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), -0.2)
        q[:, knee] = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.45)
    turn = Q.from_axis_angle(np.array([0.0, 1.0, 0.0]), yaw)
    q[:, 0] = Q.multiply(turn, q[:, 0])
    glide = np.zeros((T, 3))
    glide[:, 2] = speed * np.arange(T)
    root = offsets[0] + Q.rotate(turn, glide) + np.asarray(place)
    planted = np.zeros((T, 2), dtype=bool)
    planted[PLANT, 0] = True
    return q, root, planted


def test_runs_and_held_positions():
    assert FP.runs([0, 1, 1, 0, 1]) == [(1, 3), (4, 5)]
    xz = np.stack([np.arange(10.0), np.zeros(10)], axis=-1)
    planted = np.zeros(10, bool)
    planted[4:7] = True
    held, w = FP.held_positions(xz, planted, 2)
    assert np.allclose(w, [0, 0, 1 / 3, 2 / 3, 1, 1, 1, 2 / 3, 1 / 3, 0])
    assert np.allclose(held[4:7, 0], 5.0)                          # the run's mean
    assert np.allclose(held[2:4, 0], [2 + 1 / 3, 3 + 2 / 3])       # the offset eases in ...
    assert np.allclose(held[7:9, 0], [7 - 2 / 3, 8 - 1 / 3])       # ... and out
    assert np.array_equal(held[[0, 1, 9]], xz[[0, 1, 9]])
    single = np.zeros(10, bool)
    single[2] = True
    assert FP.held_positions(xz, single, 2)[1].max() == 0.0        # one slow frame is no stance
    # two runs close together: the offset goes straight from the end of one to the start of the next
    two = np.zeros(10, bool)
    two[1:3] = two[6:8] = True
    held, _ = FP.held_positions(xz, two, 2)
    assert np.allclose(held[1:3, 0], 1.5) and np.allclose(held[6:8, 0], 6.5)
    assert np.allclose(held[3:6, 0] - xz[3:6, 0], [-0.5 + 0.25, 0.0, 0.5 - 0.25])


def test_a_planted_toe_stays_put_at_its_height_and_nothing_else_moves(broad_character, monkeypatch):
    monkeypatch.setattr(FP, "SMOOTH_S", 0.0)  # the hold alone (the rounding: the next test)
    offsets = broad_character.offsets
    q, root, planted = skating(offsets)
    before = kinematics.forward_kinematics(q, offsets, root_position=root)[1]
    (out,), report = FP.plant_feet([q], offsets, root, planted, FPS)
    after = kinematics.forward_kinematics(out, offsets, root_position=root)[1]
    toe = J["LeftToeBase"]
    assert np.ptp(before[PLANT, toe, 2]) > 0.14                        # it slid 14.5 cm
    assert np.abs(after[PLANT, toe][:, [0, 2]] - after[PLANT, toe][:1, [0, 2]]).max() < 1e-9
    assert np.abs(after[:, :, 1] - before[:, :, 1])[:, [J["LeftFoot"], toe]].max() < 1e-9  # heights kept
    moved = np.flatnonzero(np.abs(out - q).max(axis=(1, 2)) > 0)
    ease = round(FP.EASE_S * FPS)
    assert moved.min() >= PLANT.start - ease and moved.max() < PLANT.stop + ease
    legs = [J["LeftUpLeg"], J["LeftLeg"], J["LeftFoot"]]
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in legs]
    assert np.array_equal(out[:, others], q[:, others])                 # the right leg too
    world_q = kinematics.forward_kinematics(q, offsets, root_position=root)[0]
    world_out = kinematics.forward_kinematics(out, offsets, root_position=root)[0]
    assert np.allclose(np.abs((world_q[:, J["LeftFoot"]] * world_out[:, J["LeftFoot"]]).sum(-1)), 1.0)  # foot turned not
    assert np.allclose(report.weight[PLANT, 0], 1.0) and not report.weight[:, 1].any()
    assert "left on 30, right on 0 of 60 frames" in FP.summary(report.weight)
    # eased: the slide is made up around the run, half before and half after, over the ease
    speed = np.linalg.norm(np.diff(after[:, toe][:, [0, 2]], axis=0), axis=-1)
    drift = np.ptp(before[PLANT, toe, 2])
    assert speed.max() < 0.005 + drift / 2 / ease + 1e-6


def test_the_hold_begins_and_ends_smoothly(broad_character, monkeypatch):
    offsets = broad_character.offsets
    q, root, planted = skating(offsets)
    toes = {}
    for sigma in (0.0, FP.SMOOTH_S):
        monkeypatch.setattr(FP, "SMOOTH_S", sigma)
        (out,), _ = FP.plant_feet([q], offsets, root, planted, FPS)
        toes[sigma] = kinematics.forward_kinematics(out, offsets, root_position=root)[1][:, J["LeftToeBase"]][:, [0, 2]]
    accel = {k: np.linalg.norm(np.diff(v, 2, axis=0), axis=-1).max() for k, v in toes.items()}
    assert accel[FP.SMOOTH_S] < 0.6 * accel[0.0], accel
    margin = int(np.ceil(3 * FP.SMOOTH_S * FPS))
    inner = slice(PLANT.start + margin, PLANT.stop - margin)
    assert np.abs(toes[FP.SMOOTH_S][inner] - toes[0.0][inner]).max() < 1e-6   # held in the middle of the run


def test_every_pose_gets_the_same_hold(broad_character):
    offsets = broad_character.offsets
    q, root, planted = skating(offsets)
    other = q.copy()
    other[:, J["LeftLeg"]] = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.6)
    (a, b), _ = FP.plant_feet([q, other], offsets, root, planted, FPS)
    toes = [kinematics.forward_kinematics(p, offsets, root_position=root)[1][PLANT, J["LeftToeBase"]][:, [0, 2]]
            for p in (a, b)]
    assert np.abs(toes[0] - toes[1]).max() < 1e-9


def test_the_same_whatever_the_place_and_facing(broad_character):
    offsets = broad_character.offsets
    q, root, planted = skating(offsets)
    (ref,), _ = FP.plant_feet([q], offsets, root, planted, FPS)
    for yaw, place in ((0.0, (1e4, 0.0, -3e3)), (2.1, (0.0, 0.0, 0.0)), (-0.7, (-50.0, 0.0, 8e3))):
        q2, root2, _ = skating(offsets, yaw=yaw, place=place)
        (out,), _ = FP.plant_feet([q2], offsets, root2, planted, FPS)
        assert np.abs(out[:, 1:] - ref[:, 1:]).max() < 1e-6, (yaw, place)
