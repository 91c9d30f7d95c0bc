"""Small synthetic characters and motions for tests and dry runs of the trainer.

A character is a skeleton (the canonical 22 joints) with a mesh of ellipsoids: one torso
ellipsoid cut into Hips/Spine/Spine1/Spine2 bands by height, a head, and one thin ellipsoid
along each limb bone (hands and toes get one beyond their joint). Each ellipsoid is rigidly
weighted to its joint, so the vertex sets and φ are clear-cut; in the T-pose the limbs are clear
of the torso. The distance fields are built at a low resolution. Nothing here reads files.
"""
from __future__ import annotations

import numpy as np

from ..core import body, kinematics, skeleton
from ..core import quaternion as Q

__all__ = ["synthetic_offsets", "synthetic_character", "synthetic_motions", "ellipsoid"]

J = skeleton.JOINT_INDEX


def synthetic_offsets(scale: float = 1.0, arm: float = 1.0, leg: float = 1.0) -> np.ndarray:
    """(22, 3) T-pose offsets of a simple humanoid (about 1.7 m at ``scale`` 1)."""
    o = np.zeros((skeleton.NUM_JOINTS, 3))
    o[0] = [0.0, 0.95 * leg, 0.0]
    o[1:6] = [[0, 0.10, 0], [0, 0.12, 0], [0, 0.12, 0], [0, 0.14, 0], [0, 0.10, 0]]
    for j, s in ((6, 1), (10, -1)):
        o[j:j + 4] = [[0.09 * s, -0.06, 0], [0, -0.42 * leg, 0], [0, -0.40 * leg, 0], [0, -0.05, 0.12]]
    for j, s in ((14, 1), (18, -1)):
        o[j:j + 4] = [[0.05 * s, 0.10, 0], [0.12 * s, 0, 0], [0.27 * s * arm, 0, 0], [0.25 * s * arm, 0, 0]]
    return o * scale


def ellipsoid(centre, axes, rotation=None, n_lat: int = 7, n_lon: int = 10):
    """Closed UV ellipsoid (vertices (V, 3), triangles (F, 3)); ``axes`` semi-axes along the
    local x, y, z, ``rotation`` an optional 3×3 matrix applied before ``centre``."""
    th = np.linspace(0, np.pi, n_lat)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 1.0, 0.0]], unit, [[0.0, -1.0, 0.0]]])
    rings, last = n_lat - 2, len(unit) - 1

    def idx(i, j):
        return 1 + i * n_lon + (j % n_lon)

    faces = []
    for j in range(n_lon):
        faces.append((0, idx(0, j + 1), idx(0, j)))
        faces.append((last, idx(rings - 1, j), idx(rings - 1, j + 1)))
    for i in range(rings - 1):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces += [(a, b, d), (a, d, c)]
    v = unit * np.asarray(axes, dtype=np.float64)
    if rotation is not None:
        v = v @ np.asarray(rotation).T
    return v + np.asarray(centre, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def _frame_along(d: np.ndarray) -> np.ndarray:
    """A rotation whose local y axis is the unit vector ``d``."""
    y = d / np.linalg.norm(d)
    helper = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def synthetic_character(name: str = "synth", *, scale: float = 1.0, width: float = 1.0, arm: float = 1.0,
                        leg: float = 1.0, limb_radius: float = 0.04, resolution: int = 10,
                        cross_leg_weight: float = 0.0, split: str = "train", detail: int = 1):
    """A :class:`r2et_blender.dataset.characters.CharacterTensors` built from ellipsoids.

    ``width`` scales the torso's girth, ``limb_radius`` the limbs' thickness (metres at scale 1);
    ``cross_leg_weight`` > 0 moves that much of each thigh vertex's weight to the OTHER thigh
    (a rig whose leg weights bleed across the crotch); ``detail`` multiplies the tessellation.
    """
    from ..dataset.characters import CharacterTensors

    offs = synthetic_offsets(scale, arm, leg)
    tpose = kinematics.rest_positions(offs)
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    nl, nn = 7 * detail, 10 * detail
    # torso: from just above the hips joint to the neck, split into bands
    y_lo, y_hi = tpose[0, 1] + 0.01 * scale, tpose[4, 1] + 0.02 * scale
    v, f = ellipsoid([0.0, (y_lo + y_hi) / 2, 0.0], [0.14 * width * scale, (y_hi - y_lo) / 2, 0.10 * width * scale],
                     n_lat=2 * nl, n_lon=2 * nn)
    bands = np.array([tpose[1, 1], tpose[2, 1], tpose[3, 1]])
    torso_joint = np.array([0, 1, 2, 3])[np.searchsorted(bands, v[:, 1])]
    parts.append((v, f, -1))
    # head
    parts.append(ellipsoid(tpose[5] + [0.0, 0.10 * scale, 0.0], np.array([0.08, 0.11, 0.09]) * scale,
                           n_lat=nl, n_lon=nn) + (5,))
    ends = {9: tpose[9] + [0, 0, 0.06 * scale], 13: tpose[13] + [0, 0, 0.06 * scale], 17: tpose[17] + [0.09 * scale, 0, 0],
            21: tpose[21] + [-0.09 * scale, 0, 0]}
    r = limb_radius * scale
    for j in (*range(6, 14), *range(14, 22)):
        a = tpose[j]
        b = ends[j] if j in ends else tpose[skeleton.PRIMARY_CHILD[j]]
        d = b - a
        length = np.linalg.norm(d)
        rad = r * (0.6 if j in (14, 18) else 1.0)
        v, f = ellipsoid((a + b) / 2, [rad, length / 2, rad], _frame_along(d), n_lat=nl, n_lon=nn)
        parts.append((v, f, j))
    verts, faces, joints = [], [], []
    base = 0
    for v, f, j in parts:
        verts.append(v)
        faces.append(f + base)
        joints.append(torso_joint if j < 0 else np.full(len(v), j))
        base += len(v)
    vertices = np.concatenate(verts)
    faces = np.concatenate(faces)
    joint = np.concatenate(joints)
    weights = np.zeros((len(vertices), skeleton.NUM_JOINTS), dtype=np.float32)
    weights[np.arange(len(vertices)), joint] = 1.0
    if cross_leg_weight > 0:
        for j, other in ((6, 10), (10, 6)):
            sel = joint == j
            weights[sel, j] = 1.0 - cross_leg_weight
            weights[sel, other] = cross_leg_weight
    fields = body.build_body_fields(vertices, faces, weights, tpose, resolution=resolution, truncation=0.2)
    return CharacterTensors(
        name=name, split=split, offsets=offs, present=np.ones(skeleton.NUM_JOINTS, dtype=bool),
        phi=body.shape_descriptor(vertices, weights), vertices=vertices.astype(np.float32),
        faces=faces.astype(np.int32), weights=weights, vertex_sets=body.vertex_sets(weights), fields=fields,
        card={"name": name, "split": split, "synthetic": True},
    )


def synthetic_motions(num_clips: int = 3, frames: int = 80, window: int = 60, seed: int = 0,
                      amplitude: float = 0.35):
    """A :class:`r2et_blender.training.data.MotionData` of random smooth motions: each joint
    rotates about a slowly varying axis-angle (smoothed noise of ``amplitude`` radians); the root
    walks forward with a small yaw rate. Windows: stride ``window // 2``."""
    from ..dataset.build import windows
    from .data import MotionData

    rng = np.random.default_rng(seed)
    rots, vels, offsets = [], [], []
    k = np.exp(-0.5 * (np.arange(-12, 13) / 5.0) ** 2)
    k /= k.sum()
    for c in range(num_clips):
        noise = rng.normal(size=(frames + 24, skeleton.NUM_JOINTS, 3))
        smooth = np.stack([np.stack([np.convolve(noise[:, j, a], k, mode="valid") for a in range(3)], -1)
                           for j in range(skeleton.NUM_JOINTS)], 1)[:frames]
        aa = amplitude * smooth / max(1e-9, smooth.std())
        angle = np.linalg.norm(aa, axis=-1)
        axis = aa / np.maximum(angle, 1e-12)[..., None]
        q = Q.from_axis_angle(axis, angle)
        rots.append(q.astype(np.float32))
        v = np.zeros((frames, 4))
        v[:, 2] = 0.02 + 0.01 * rng.normal()
        v[:, 1] = 0.002 * np.sin(np.arange(frames) / 5.0)
        v[:, 3] = 0.01 * rng.normal()
        vels.append(v.astype(np.float32))
        offsets.append(synthetic_offsets(1.0 + 0.05 * c))
    lengths = np.full(num_clips, frames, dtype=np.int64)
    return MotionData(np.concatenate(rots), np.concatenate(vels), np.stack(offsets).astype(np.float32), lengths,
                      windows(lengths, window, max(1, window // 2), cover_end=True), window)
