"""The semantic refinement of the arms (core.semantic_refine): it lowers the semantic loss
against the performer on every frame it changes, moves the arm joints only, changes nothing where
the pose already means what the performer's does, and does not depend on the skeletons' units,
place or facing."""
from __future__ import annotations

import numpy as np

from r2et_blender.core import quaternion as Q
from r2et_blender.core import semantic_refine as SR
from r2et_blender.core import skeleton
from test_contact_guard import pose

ARMS = [j for limb in SR.ARM_LIMBS for j in skeleton.LIMB_JOINTS[limb]]


def _skeletons(broad_geo):
    """(performer, target) offsets: the broad character's, and the same with arms 30 % longer."""
    src = np.array(broad_geo.offsets, dtype=np.float64)
    tgt = src.copy()
    for limb in SR.ARM_LIMBS:
        for j in skeleton.LIMB_JOINTS[limb][1:] + (skeleton.LIMB_JOINTS[limb][-1] + 1,):
            tgt[j] *= 1.3
    return src, tgt


def _moving_pose(t: int) -> np.ndarray:
    q = pose(t, left_fold=1.6, right_fold=0.8, right_raise=0.6)
    wobble = Q.from_axis_angle([1.0, 0.0, 0.0], 0.3 * np.sin(np.linspace(0.0, 3.0, t)))
    q[:, skeleton.JOINT_INDEX["LeftArm"]] = Q.multiply(q[:, skeleton.JOINT_INDEX["LeftArm"]], wobble)
    return q


def test_it_lowers_the_loss_with_the_arm_joints_only(broad_geo):
    src, tgt = _skeletons(broad_geo)
    q = _moving_pose(10)
    target = SR.performer_matrices(q, src)
    out, report = SR.refine_arms(q, tgt, target)
    assert report.kept.all()
    assert (report.loss_after < report.loss_before).all()
    others = [j for j in range(skeleton.NUM_JOINTS) if j not in ARMS]
    assert np.array_equal(out[:, others], q[:, others])
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    assert np.degrees(Q.angle_between(q[:, ARMS], out[:, ARMS])).max() < 30.0   # a refinement, not a new pose


def test_nothing_changes_where_the_pose_already_means_the_performers(broad_geo):
    src, _ = _skeletons(broad_geo)
    q = _moving_pose(6)
    out, report = SR.refine_arms(q, src * 1.7, SR.performer_matrices(q, src))   # the same skeleton, scaled
    assert np.allclose(out, q, atol=1e-6) and not report.kept.any()


def test_units_place_and_facing_do_not_change_the_refinement(broad_geo):
    src, tgt = _skeletons(broad_geo)
    q = _moving_pose(8)
    out, _ = SR.refine_arms(q, tgt, SR.performer_matrices(q, src), smoothing_frames=1.5)
    yaw = Q.from_axis_angle([0.0, 1.0, 0.0], 2.0)
    turned = q.copy()
    turned[:, 0] = Q.multiply(yaw, q[:, 0])
    out2, _ = SR.refine_arms(turned, 100.0 * tgt, SR.performer_matrices(turned, 0.01 * src), smoothing_frames=1.5)
    assert np.degrees(Q.angle_between(out[:, ARMS], out2[:, ARMS])).max() < 1e-4


def test_an_empty_clip_is_returned_as_it_is(broad_geo):
    src, tgt = _skeletons(broad_geo)
    out, report = SR.refine_arms(np.zeros((0, skeleton.NUM_JOINTS, 4)), tgt, np.zeros((0, 22, 22)))
    assert out.shape == (0, skeleton.NUM_JOINTS, 4) and len(report.kept) == 0


def test_the_jacobian_is_the_matrix_change_under_each_joints_rotation(broad_geo):
    src, tgt = _skeletons(broad_geo)
    q = _moving_pose(3)
    joints = list(skeleton.LIMB_JOINTS["left_arm"])
    wrist = skeleton.JOINT_INDEX["LeftHand"]
    base, jac, height = SR._jacobian(q, tgt, joints, wrist)
    from r2et_blender.core import kinematics

    y0 = kinematics.forward_kinematics(q, tgt)[1][:, wrist, 1]
    assert np.allclose(base, SR.performer_matrices(q, tgt).reshape(3, -1), atol=1e-12)
    eps = 1e-6
    for c, (j, a) in enumerate((j, a) for j in joints for a in range(3)):
        qp = q.copy()
        qp[:, j] = Q.multiply(q[:, j], Q.from_axis_angle(np.eye(3)[a], eps))
        fd = (SR.performer_matrices(qp, tgt).reshape(3, -1) - base) / eps
        assert np.allclose(jac[:, c], fd, atol=1e-5)
        dy = (kinematics.forward_kinematics(qp, tgt)[1][:, wrist, 1] - y0) / eps
        assert np.allclose(height[:, c], dy, atol=1e-5)


def test_the_weight_holds_an_arm_and_the_hands_keep_their_height(broad_geo):
    """An arm with weight 0 (the performer's hand on its body) is not moved; with the height term
    the wrists move by less in height than without it."""
    from r2et_blender.core import kinematics

    src, tgt = _skeletons(broad_geo)
    q = _moving_pose(8)
    target = SR.performer_matrices(q, src)
    weight = np.tile([0.0, 1.0], (8, 1))
    out, _ = SR.refine_arms(q, tgt, target, weight=weight)
    left, right = list(skeleton.LIMB_JOINTS["left_arm"]), list(skeleton.LIMB_JOINTS["right_arm"])
    assert np.allclose(out[:, left], q[:, left], atol=1e-12)
    assert not np.allclose(out[:, right], q[:, right])
    wrists = [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]]

    def rise(r):
        return np.abs(kinematics.forward_kinematics(r, tgt)[1][:, wrists, 1]
                      - kinematics.forward_kinematics(q, tgt)[1][:, wrists, 1]).max()

    held, _ = SR.refine_arms(q, tgt, target)
    free, _ = SR.refine_arms(q, tgt, target, keep_height=0.0)
    assert rise(held) < 0.5 * rise(free)


def test_the_arms_of_touching_hands_are_left_to_the_contact_steps():
    """The weight: 0 where the performer's hand touches its body (within 2 cm, or 6 cm of a fitted
    body) or its other hand, 1 far from it; None without a performer body."""
    dist = np.full((30, 2), 0.3)
    dist[:10, 0], dist[10:20, 0] = 0.0, 0.05
    w = SR.untouched_weight(dist)
    assert w[5, 0] < 0.01 and w[15, 0] > 0.99 and w[25, 0] > 0.99 and np.allclose(w[:, 1], 1.0)
    wf = SR.untouched_weight(dist, fitted=True)
    assert wf[15, 0] < 0.01 and wf[25, 0] > 0.99
    claps = np.zeros(30)
    claps[20:] = 1.0
    assert (SR.untouched_weight(dist, claps=claps)[25] < 0.01).all()
    assert SR.untouched_weight(None) is None
