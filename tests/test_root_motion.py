"""Facing-frame root motion: split and integrate back."""
import numpy as np

from r2et_blender.core import kinematics, quaternion as Q, root_motion as R, skeleton as S


def _walk(t=90, turn=0.02):
    rng = np.random.default_rng(0)
    offsets = np.zeros((22, 3))
    for j in range(1, 22):
        offsets[j] = rng.normal(scale=0.05, size=3)
    offsets[S.JOINT_INDEX["LeftUpLeg"]] = (0.1, -0.05, 0)
    offsets[S.JOINT_INDEX["RightUpLeg"]] = (-0.1, -0.05, 0)
    offsets[S.JOINT_INDEX["LeftShoulder"]] = (0.05, 0.1, 0)
    offsets[S.JOINT_INDEX["RightShoulder"]] = (-0.05, 0.1, 0)
    offsets[0] = (0, 0.9, 0)
    yaw = 0.3 + turn * np.arange(t)
    rot = Q.identity((t, 22))
    rot[:, 0] = R.yaw_quaternion(yaw)
    rot[:, 1:] = Q.normalize(Q.identity((t, 21)) + 0.05 * rng.normal(size=(t, 21, 4)))
    fwd = np.stack([np.sin(yaw), np.zeros(t), np.cos(yaw)], axis=1)
    pos = offsets[0] + np.cumsum(0.03 * fwd, axis=0)
    return rot, pos, offsets, yaw


def test_facing_follows_the_body():
    rot, pos, offsets, yaw = _walk()
    est = R.facing_yaw(kinematics.forward_kinematics(rot, offsets, root_position=pos)[1], sigma=0)
    assert np.allclose(np.angle(np.exp(1j * (est - yaw))), 0, atol=0.2)


def test_round_trip():
    rot, pos, offsets, _ = _walk()
    fm = R.to_facing(rot, pos, offsets)
    assert fm.velocity.shape == (len(pos), 4)
    # Walking forward: the facing-frame velocity is mostly +Z, turning at the set rate.
    assert np.median(fm.velocity[:, 2]) > 0.025 and abs(np.median(fm.velocity[:, 0])) < 0.01
    assert np.allclose(np.median(fm.velocity[:, 3]), 0.02, atol=0.005)
    rot2, pos2 = R.from_facing(fm)
    assert np.abs(pos2 - pos).max() < 1e-9
    assert np.degrees(Q.angle_between(rot2, rot)).max() < 1e-6
