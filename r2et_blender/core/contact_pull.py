"""Contact pull inputs of the shape-aware module and the gate (this project's addition; config
field ``contact_pull``, which needs ``contact_features``).

The contact features (:mod:`.contact_features`) tell the limb networks how far each hand and
forearm is from the body under q^γ and the body's outward normal there, in the root's frame. To
turn that into a correction, a network must still work out which rotation of which arm joint
moves the region along the normal, and that depends on the whole arm's pose: a mapping it learned
on the training motions' poses and that did not carry over to another capture session's poses
(the probe's figures: ``docs/training.md``). These inputs hand it that derivative, the
same way :mod:`.semantic_inputs` hands ΔF_s the semantic loss's:

for each region r (:data:`.contact_features.REGIONS`) and each joint j the shape module turns on
r's arm (:data:`.skeleton.LIMB_JOINTS`, clavicle, upper arm, forearm),

    J_rj = R_jᵀ ((x_r − p_j) × n_r) / size × :data:`PULL_SCALE`,

the derivative of the region's signed distance to the body (along the normal n_r) with respect to
a small residual rotation composed on the right of joint j, as a rotation vector in the joint's
own frame (the space of the residual the limb network outputs); R_j is the joint's world rotation
and p_j its position under q^γ on the target skeleton, root at the origin. ``x_r`` stands for the
region: the wrist for a hand, the forearm's midpoint for a forearm (the contact features do not
carry their nearest point; the lever differs by a few centimetres). ``size`` is the skeleton's
sum of bone lengths, so the inputs do not depend on the character's scale. Each J comes twice:
as it is and multiplied by the region's (scaled, clipped) signed distance, the first-order step
that closes the gap. A target without body geometry has zero normals, hence zero inputs.

Frames: canonical (Y up, metres), local rotations T-pose relative ``(w, x, y, z)``. The numpy
function is the definition; its torch twin (:func:`..r2et.torch_inputs.pull_inputs_torch`) computes the same numbers (a test compares them, and
the derivative against a finite difference).
"""
from __future__ import annotations

import numpy as np

from . import contact_features as CF
from . import kinematics
from . import quaternion as Q
from . import skeleton

__all__ = ["PULL_SCALE", "ARM_OF_REGION", "NUM_INPUTS", "region_points", "distance_jacobian", "pull_inputs"]

PULL_SCALE = 25.0
"""Brings the inputs near a standard deviation of 1 (measured on Copy poses of training windows on
the training characters: J 0.88, J · distance 0.60)."""

ARM_OF_REGION: tuple[str, ...] = ("left_arm", "right_arm", "left_arm", "right_arm")
"""The limb (of :data:`.skeleton.LIMB_JOINTS`) whose joints move each of :data:`.contact_features.REGIONS`."""
_JOINTS = np.array([skeleton.LIMB_JOINTS[a] for a in ARM_OF_REGION], dtype=np.int64)        # (R, 3)
_J = skeleton.JOINT_INDEX
_REGION_ENDS = np.array([(_J["LeftHand"], _J["LeftHand"]), (_J["RightHand"], _J["RightHand"]),
                         (_J["LeftForeArm"], _J["LeftHand"]), (_J["RightForeArm"], _J["RightHand"])], dtype=np.int64)
"""Per region the two joints whose positions' mean stands for it (a hand: its wrist twice)."""
NUM_INPUTS = len(CF.REGIONS) * _JOINTS.shape[1] * 6
"""Per frame: 4 regions × 3 joints × (J, J · distance) = 72."""
_NR = len(CF.REGIONS)


def region_points(pos: np.ndarray) -> np.ndarray:
    """(..., R, 3) the point standing for each region, from joint positions (..., 22, 3)."""
    return 0.5 * (pos[..., _REGION_ENDS[:, 0], :] + pos[..., _REGION_ENDS[:, 1], :])


def distance_jacobian(world: np.ndarray, joint_pos: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(..., J, 3) the derivative of a point's signed distance along ``normal`` (..., 3) with
    respect to a small residual rotation composed on the right of each of J joints, as a
    rotation vector in the joint's own frame: R_jᵀ ((x − p_j) × n), with the joints' world
    rotations ``world`` (..., J, 4), their positions ``joint_pos`` (..., J, 3) and the point x
    ``point`` (..., 3) moved by all of them (metres; unscaled)."""
    lever = np.cross(np.asarray(point)[..., None, :] - joint_pos, np.asarray(normal)[..., None, :])
    return Q.rotate(Q.conjugate(world), lever)


def _size(offsets: np.ndarray) -> np.ndarray:
    return np.linalg.norm(offsets[..., 1:, :], axis=-1).sum(-1)


def pull_inputs(q: np.ndarray, offsets: np.ndarray, features: np.ndarray) -> np.ndarray:
    """(..., NUM_INPUTS) pull inputs of local rotations ``q`` (..., T, 22, 4) on the skeleton
    ``offsets`` (..., 22, 3) (one per leading index, shared over the frames) with the contact
    ``features`` (..., T, NUM_FEATURES) of the same poses."""
    q = np.asarray(q, np.float64)
    offs = np.asarray(offsets, np.float64)[..., None, :, :]
    feats = np.asarray(features, np.float64)
    world, pos = kinematics.forward_kinematics(q, offs, root_position=np.zeros(q.shape[:-2] + (3,)))
    dist = feats[..., :_NR]                                                    # (..., T, R)
    normal = feats[..., _NR:4 * _NR].reshape(feats.shape[:-1] + (_NR, 3))      # (..., T, R, 3)
    x = region_points(pos)                                                     # (..., T, R, 3)
    size = _size(np.broadcast_to(offs, q.shape[:-1] + (3,)))[..., None, None, None]
    jac = distance_jacobian(world[..., _JOINTS, :], pos[..., _JOINTS, :], x, normal) * (PULL_SCALE / size)
    both = np.concatenate((jac, jac * dist[..., None, None]), axis=-1)        # (..., T, R, 3, 6)
    return both.reshape(q.shape[:-2] + (NUM_INPUTS,))
