"""Torch twin of :mod:`r2et_blender.core.contact_features` for training batches (no gradient:
the features are inputs of the shape-aware module and the gate, not something they optimise).

The numpy module is the definition (inference uses it); ``tests/test_contact_features.py`` holds
this one to it.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ..core import contact_features as CF
from ..core import skeleton
from ..r2et.torch_ops import forward_kinematics
from ..r2et import torch_quaternion as TQ

__all__ = ["TorchContactGeometry", "region_distances", "batch_features"]


class TorchContactGeometry:
    """A :class:`~r2et_blender.core.contact_features.ContactGeometry` as float32 tensors."""

    def __init__(self, geo: CF.ContactGeometry):
        f = dict(dtype=torch.float32)
        self.offsets = torch.as_tensor(geo.offsets, **f)
        self.height = float(geo.height)
        self.tpose = torch.as_tensor(geo.tpose_positions, **f)
        self.points = torch.as_tensor(geo.points.reshape(-1, 3), **f)
        self.weights = torch.as_tensor(geo.point_weights.reshape(-1, skeleton.NUM_JOINTS), **f)
        self.valid = torch.as_tensor(geo.point_valid.reshape(-1))
        self.regions, self.per_region = geo.points.shape[:2]
        self.part_joints = torch.as_tensor(geo.part_joints, dtype=torch.long)
        self.normals = torch.as_tensor(geo.normals, **f)
        self.plane_offsets = torch.as_tensor(geo.plane_offsets, **f)
        self.planes = torch.as_tensor(geo.planes)                                      # (P, 4, F)

    @property
    def num_parts(self) -> int:
        return int(self.part_joints.numel())


@torch.no_grad()
def region_distances(geo: TorchContactGeometry, q: torch.Tensor, offsets: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """As :func:`core.contact_features.region_distances`: local rotations ``q`` (L, 22, 4) on
    ``offsets`` (default the geometry's own skeleton) → distances (L, R), normals (L, R, 3)."""
    q = q.float()
    flat = q.shape[0]
    r, k = geo.regions, geo.per_region
    if geo.num_parts == 0 or not bool(geo.valid.any()):
        return torch.full((flat, r), float("inf")), torch.zeros(flat, r, 3)
    offs = geo.offsets if offsets is None else offsets.float()
    world, pos = forward_kinematics(q, offs, root=q.new_zeros(flat, 3))
    rot = TQ.to_matrix(world)                                                 # (L, 22, 3, 3)
    trans = pos - (rot @ geo.tpose[..., None])[..., 0]
    affine = torch.cat((rot.flatten(-2), trans), dim=-1)                        # (L, 22, 12)
    blended = geo.weights @ affine                                              # (L, N, 12)
    x = (blended[..., :9].unflatten(-1, (3, 3)) @ geo.points[..., None])[..., 0] + blended[..., 9:]
    # per part: the points in its T-pose frame (row vectors: (x − P_j) R_j + P^T_j) and the
    # largest plane distance over its faces; the body = the nearest part
    d = torch.full(x.shape[:2], float("inf"))
    part = torch.zeros(x.shape[:2], dtype=torch.long)
    ones = x.new_ones(x.shape[:2] + (1,))
    for p in range(geo.num_parts):
        j = int(geo.part_joints[p])
        xt = (x - pos[:, j, None, :]) @ rot[:, j] + geo.tpose[j]
        sp = (torch.cat((xt, ones), dim=-1) @ geo.planes[p]).amax(dim=-1)           # (L, N)
        closer = sp < d
        d = torch.where(closer, sp, d)
        part = torch.where(closer, torch.full_like(part, p), part)
    d = torch.where(geo.valid, d, torch.full_like(d, float("inf"))).reshape(flat, r, k)
    dist, near = d.min(dim=-1)                                                  # (L, R)
    # the outward normal at each region's nearest point: its part's most distant face plane
    li = torch.arange(flat)[:, None]
    n_idx = torch.arange(r) * k + near
    p_star = part[li, n_idx]                                                    # (L, R)
    j_star = geo.part_joints[p_star]
    r_part = rot[li, j_star]                                                    # (L, R, 3, 3)
    xt = ((x[li, n_idx] - pos[li, j_star])[..., None, :] @ r_part)[..., 0, :] + geo.tpose[j_star]
    s = (geo.normals[p_star] @ xt[..., None])[..., 0] + geo.plane_offsets[p_star]   # (L, R, F)
    n_local = geo.normals[p_star].gather(-2, s.argmax(-1)[..., None, None].expand(flat, r, 1, 3))[..., 0, :]
    normal = (r_part @ n_local[..., None])[..., 0]
    normal = torch.where(torch.isfinite(dist)[..., None], normal, torch.zeros_like(normal))
    return dist, normal


def _scaled(dist: torch.Tensor, height) -> torch.Tensor:
    x = dist / height * CF.DISTANCE_SCALE
    return torch.nan_to_num(x, posinf=1.0, neginf=-1.0).clamp(-1.0, 1.0)


@torch.no_grad()
def batch_features(q_target: torch.Tensor, char_B: Sequence[int], q_source: torch.Tensor, char_A: Sequence[int],
                   geometries: Sequence[TorchContactGeometry | None], source_known: torch.Tensor | None = None
                   ) -> torch.Tensor:
    """(B, T, NUM_FEATURES) features of a batch: ``q_target`` (B, T, 22, 4) on the targets
    ``char_B`` (character indices into ``geometries``), the source's ``q_source`` on ``char_A``.
    ``source_known`` (B,) bool: samples whose source body the networks may see (the others get
    the unknown-source features, as a motion without a performer mesh would)."""
    b, t = q_target.shape[:2]
    nr = len(CF.REGIONS)
    out = torch.zeros(b, t, CF.NUM_FEATURES)
    out[..., :nr] = 1.0
    char_A, char_B = np.asarray(char_A), np.asarray(char_B)
    known = torch.ones(b, dtype=torch.bool) if source_known is None else source_known.bool()
    for c in np.unique(char_B):
        geo = geometries[int(c)]
        if geo is None:
            continue
        idx = torch.as_tensor(np.flatnonzero(char_B == c))
        d, n = region_distances(geo, q_target[idx].reshape(-1, skeleton.NUM_JOINTS, 4))
        out[idx, :, :nr] = _scaled(d, geo.height).reshape(len(idx), t, nr)
        out[idx, :, nr:nr * 4] = n.reshape(len(idx), t, nr * 3)
    for c in np.unique(char_A):
        geo = geometries[int(c)]
        if geo is None:
            continue
        sel = torch.as_tensor(char_A == c) & known
        idx = torch.nonzero(sel).flatten()
        if not len(idx):
            continue
        d, _ = region_distances(geo, q_source[idx].reshape(-1, skeleton.NUM_JOINTS, 4))
        out[idx, :, nr * 4:nr * 4 + CF.SOURCE_REGIONS] = _scaled(d[:, :CF.SOURCE_REGIONS], geo.height).reshape(
            len(idx), t, CF.SOURCE_REGIONS)
        out[idx, :, -1] = 1.0
    return out
