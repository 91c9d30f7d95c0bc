"""Sample points of the target's upper arms, for the push-out (:mod:`.push_out`).

Why: the contact features and the push-out first looked at the hands and forearms only. On a
bulky target the upper arm of a hanging or swinging arm (walks, runs) lies against the side of
the chest and belly and sinks into it; on the validation walks that is most of the arms'
penetration left after the push-out (the upper arm's vertices, from a fifth to two thirds of the
way down the bone), and the skeleton-aware module, which lowers the arms a little, made it
slightly worse than Copy's. The networks' features stay as they were trained (hands and
forearms); these points only add constraints to the push-out.

The samples: :data:`.contact_features.POINTS_PER_REGION` farthest-point samples of the T-pose
vertices dominantly weighted to each upper arm joint, leaving out those less than
:data:`REST_CLEARANCE_M` outside the body hulls in the T-pose (the seam where the arm meets the
shoulder, inside the chest's convex hull already at rest: no pose can take them out). They share
the target's hulls, so :func:`.contact_features.point_distances` measures them as it does the
hands. Canonical T-pose frame, reference metres (:mod:`.canonical`). numpy only.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import body
from . import contact_features as CF
from . import skeleton

__all__ = ["UPPER_ARMS", "REST_CLEARANCE_M", "upper_arm_geometry", "rest_distances"]

UPPER_ARMS: tuple[int, int] = (skeleton.JOINT_INDEX["LeftArm"], skeleton.JOINT_INDEX["RightArm"])
"""The two regions' joints, in :data:`.push_out.ARMS` order (left, right)."""
REST_CLEARANCE_M = 0.01
"""How far outside the hulls (reference metres of the body-normalised form) a vertex must be in
the T-pose to be sampled."""


def rest_distances(geo: CF.ContactGeometry, points) -> np.ndarray:
    """Signed distance (metres, negative inside) of T-pose ``points`` (N, 3) to ``geo``'s body
    hulls in the T-pose: the largest face-plane distance of each part, the least over the parts;
    +inf without parts."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = np.full(len(p), np.inf)
    for part in range(geo.num_parts):
        d = np.minimum(d, (p @ geo.normals[part].T + geo.plane_offsets[part]).max(axis=1))
    return d


def upper_arm_geometry(geo: CF.ContactGeometry | None, vertices, weights) -> CF.ContactGeometry | None:
    """``geo`` with its regions replaced by the two upper arms' samples (module docstring):
    points (2, K, 3), weights (2, K, 22), valid (2, K); the same skeleton and hulls. None
    without ``geo`` or without any sample (no mesh, no parts, or no upper-arm vertices clear of
    the body)."""
    if geo is None or geo.num_parts == 0:
        return None
    v = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    k = CF.POINTS_PER_REGION
    pts = np.zeros((len(UPPER_ARMS), k, 3))
    pw = np.zeros((len(UPPER_ARMS), k, skeleton.NUM_JOINTS))
    valid = np.zeros((len(UPPER_ARMS), k), dtype=bool)
    if len(v):
        dom = body.dominant_joint(w)
        for r, j in enumerate(UPPER_ARMS):
            idx = np.flatnonzero(dom == j)
            idx = idx[rest_distances(geo, v[idx]) >= REST_CLEARANCE_M] if len(idx) else idx
            pick = idx[CF.farthest_points(v[idx], k)] if len(idx) else idx
            pts[r, :len(pick)] = v[pick]
            pw[r, :len(pick)] = w[pick]
            valid[r, :len(pick)] = True
    if not valid.any():
        return None
    return replace(geo, points=pts, point_weights=pw, point_valid=valid)
