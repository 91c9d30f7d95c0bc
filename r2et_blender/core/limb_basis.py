"""The basis rotations of limb bones from their own joints' local rotations, without the
forward kinematics of the whole rig (the balance sliders' re-blend rewrites a few limb bones
many times).

:func:`..rig.pose_from_result` poses a bone mapped to joint j at ``W_j · D · R_rest`` and writes
``rel · pose_parent⁻¹ · pose`` as its basis. When the nearest mapped ancestor bone a of the bone
is mapped to j's skeleton parent, ``W_a⁻¹ W_j`` is j's local rotation q_j, so

    basis = rel · G⁻¹ · (D_a R_rest,a)⁻¹ · q_j · (D R_rest)

where G is the product of what the bones between a and the bone add (a bone left at its rest
relative to its parent: ``R_rest,p⁻¹ R_rest``; an extra bone with a rotation of its own, e.g. a
twist bone: ``R_rest,p⁻¹ D_p⁻¹ · E(t) · D R_rest``). Without extra bones in between the map is a
constant 4 × 4 matrix; with them its left factor changes per frame, set once per cache.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import quaternion as Q
from . import skeleton as S
from .bone_names import normalize_name
from .types import Rig


@dataclass
class LimbBasis:
    joints: np.ndarray
    """(n,) the joint of each bone."""
    maps: np.ndarray
    """(n, 4, 4) the constant part: basis = left(t) ⊗ (maps · q_j)."""
    left: dict[int, np.ndarray]
    """{position among the bones: (T, 4) left factor per frame} where an extra bone lies between."""

    def subset(self, rows: Sequence[int]) -> "LimbBasis":
        rows = list(rows)
        return LimbBasis(self.joints[rows], self.maps[rows],
                         {k: self.left[i] for k, i in enumerate(rows) if i in self.left})

    def basis(self, local: np.ndarray) -> np.ndarray:
        """(n, T, 4) unit basis rotations (bone first) from the joints' local rotations (T, n, 4)."""
        out = np.matmul(np.asarray(local).transpose(1, 0, 2), self.maps.transpose(0, 2, 1))
        for k, left in self.left.items():
            out[k] = Q.multiply(left, out[k])
        return Q.normalize(out)


def _matrix(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(4, 4) matrix of q ↦ left ⊗ q ⊗ right (its column k: the image of the k-th unit quaternion)."""
    return Q.multiply(Q.multiply(left, np.eye(4)), right).T


def limb_basis(rig: Rig, bones: Sequence[int], extra_rotations: dict[str, np.ndarray] | None = None
               ) -> LimbBasis | None:
    """The :class:`LimbBasis` of ``bones`` (indices into ``rig``), or None when one of them is not
    a mapped joint whose nearest mapped ancestor is its joint's skeleton parent (then use
    :func:`..rig.pose_from_result`). ``extra_rotations``: as for ``pose_from_result``."""
    extra_rotations = extra_rotations or {}
    joint_of = {int(b): j for j, b in enumerate(rig.joint_bones) if b >= 0}
    parents = [int(p) for p in rig.parents]
    rr, d = rig.rest_rotations, rig.alignment
    joints, maps, left = [], [], {}
    for k, b in enumerate(int(b) for b in bones):
        j = joint_of.get(b)
        if j is None or S.PARENTS[j] < 0:
            return None
        chain, a = [], parents[b]
        while a >= 0 and a not in joint_of:
            chain.append(a)
            a = parents[a]
        if a < 0 or joint_of[a] != S.PARENTS[j]:
            return None
        g, varying = Q.identity(()), False  # pose_parent(b) = pose_a · g
        for x in reversed(chain):
            p = parents[x]
            key = normalize_name(rig.bone_names[x])
            if key in extra_rotations:
                up = Q.multiply(Q.inverse(rr[p]), Q.inverse(d[p]))
                g = Q.multiply(Q.multiply(Q.multiply(g, up), np.asarray(extra_rotations[key], dtype=np.float64)),
                               Q.multiply(d[x], rr[x]))
                varying = True
            else:
                g = Q.multiply(g, Q.multiply(Q.inverse(rr[p]), rr[x]))
        rel = Q.multiply(Q.inverse(rr[b]), rr[parents[b]])
        lft = Q.multiply(Q.multiply(rel, Q.inverse(g)), Q.inverse(Q.multiply(d[a], rr[a])))
        right = Q.multiply(d[b], rr[b])
        if varying:
            left[k] = lft
            maps.append(_matrix(Q.identity(()), right))
        else:
            maps.append(_matrix(lft, right))
        joints.append(j)
    return LimbBasis(np.asarray(joints, dtype=np.int64), np.asarray(maps).reshape(-1, 4, 4), left)
