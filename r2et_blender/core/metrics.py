"""Quality measures of a retargeted motion, on posed meshes and joints (the benchmark's and the
add-on's readout). Canonical frame, metres in, centimetres out where stated.

Inside/outside is decided on the posed mesh surface. The benchmark (``inside="winding"``, the
default) uses the generalized winding number of the torso+head triangles (libigl's fast winding
number when available, else an exact vectorised solid-angle sum, which is also the brute-force
reference of the tests) and libigl's (else trimesh's) point-mesh distance. The add-on's readout
(``inside="ray"``) uses :mod:`.surface_queries` instead: the same surface closed at its cuts, a
signed ray crossing count and a pruned exact distance, in numpy only (milliseconds per frame; it
agrees with the winding number except within the cuts' caps).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics, surface_queries
from . import skeleton as S
from .semantic_inputs import semantic_loss

J = S.JOINT_INDEX
BODY_SURFACE_JOINTS = (0, 1, 2, 3, 4, 5, 14, 18)
"""Joints whose vertices form the body surface (torso, neck, head, and the shoulders, which
close the torso at the top of the arms)."""
LIMB_VERTEX_SETS: dict[str, tuple[int, ...]] = {
    "left_arm": S.VERTEX_SETS["left_arm"],
    "right_arm": S.VERTEX_SETS["right_arm"],
    "left_leg": S.VERTEX_SETS["left_leg"],
    "right_leg": S.VERTEX_SETS["right_leg"],
}
HANDS = {"left": (J["LeftHand"],), "right": (J["RightHand"],)}
CONTACT_CM = 2.0


def dominant(weights: np.ndarray) -> np.ndarray:
    return np.asarray(weights).argmax(axis=1)


def body_faces(faces: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Triangles of the torso+head surface: all three vertices dominated by a body joint."""
    d = dominant(weights)
    on_body = np.isin(d, BODY_SURFACE_JOINTS)
    return np.asarray(faces)[on_body[faces].all(axis=1)]


def vertex_groups(weights: np.ndarray, groups: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    d = dominant(weights)
    return {name: np.flatnonzero(np.isin(d, joints)) for name, joints in groups.items()}


def skin(vertices: np.ndarray, weights: np.ndarray, tpose_positions: np.ndarray,
         world_rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Linear blend skinning from the T-pose (numpy): (V,3) T-pose vertices, (V,22) weights,
    (22,3) T-pose joint positions, (T,22,4) world rotations, (T,22,3) joint positions → (T,V,3)."""
    from . import quaternion as Q

    r = Q.to_matrix(world_rotations)                                     # (T,22,3,3)
    t = positions - np.einsum("tjab,jb->tja", r, tpose_positions)        # (T,22,3)
    m = np.concatenate([r, t[..., None]], axis=-1)                       # (T,22,3,4)
    tt = m.shape[0]
    blended = (np.asarray(weights, np.float64) @ m.transpose(1, 0, 2, 3).reshape(S.NUM_JOINTS, -1))
    blended = blended.reshape(len(vertices), tt, 3, 4)
    v1 = np.concatenate([np.asarray(vertices, np.float64), np.ones((len(vertices), 1))], axis=1)
    return np.einsum("vtab,vb->tva", blended, v1)


def winding_number_exact(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Generalized winding number by summing triangle solid angles (Van Oosterom–Strackee)."""
    return surface_queries.winding_number(np.asarray(vertices, np.float64)[np.asarray(faces)], points, chunk)


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    try:
        import igl
    except ImportError:
        return winding_number_exact(vertices, faces, points)
    return igl.fast_winding_number(np.ascontiguousarray(vertices, np.float64),
                                   np.ascontiguousarray(faces, np.int64), np.ascontiguousarray(points, np.float64))


def surface_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to a triangle mesh (metres); needs libigl or trimesh."""
    try:
        import igl
    except ImportError:
        try:
            import trimesh
        except ImportError:
            from .optional import missing_extra

            raise missing_extra("libigl or trimesh", "test", "the benchmark's point-mesh distance") from None

        return trimesh.proximity.closest_point(trimesh.Trimesh(vertices, faces, process=False), points)[1]
    d2 = igl.point_mesh_squared_distance(np.ascontiguousarray(points, np.float64),
                                         np.ascontiguousarray(vertices, np.float64),
                                         np.ascontiguousarray(faces, np.int64))[0]
    return np.sqrt(d2)


@dataclass
class BodyGeometry:
    """What the mesh measures need of a character (computed once)."""

    vertices: np.ndarray       # (V,3) T-pose
    weights: np.ndarray        # (V,22)
    tpose_positions: np.ndarray
    body_faces: np.ndarray
    limbs: dict[str, np.ndarray]
    hands: dict[str, np.ndarray]
    rest_inside: dict[str, np.ndarray]
    """Per limb: vertices already inside the body in the T-pose (seams), excluded from counts."""
    inside_method: str = "winding"
    """``"winding"`` (the benchmark's) or ``"ray"`` (the readout's, :mod:`.surface_queries`)."""
    closed: surface_queries.ClosedSurface | None = None
    """The body surface closed at its cuts (``"ray"`` only)."""

    @classmethod
    def of(cls, vertices, faces, weights, offsets, inside: str = "winding") -> "BodyGeometry":
        if inside not in ("winding", "ray"):
            raise ValueError(f"inside must be 'winding' or 'ray', got {inside!r}")
        tpose = kinematics.rest_positions(offsets)
        bf = body_faces(faces, weights)
        limbs = vertex_groups(weights, LIMB_VERTEX_SETS)
        v = np.asarray(vertices)
        closed = surface_queries.closed_surface(v, bf) if inside == "ray" else None
        geo = cls(v, np.asarray(weights), tpose, bf, limbs, vertex_groups(weights, HANDS), {}, inside, closed)
        geo.rest_inside.update(
            {k: geo.inside_mask(v, v[idx]) for k, idx in limbs.items()})
        return geo

    def inside_mask(self, posed: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(P,) bool: ``points`` inside the body surface of the posed vertices ``posed`` (V, 3)."""
        if self.inside_method == "ray":
            return self.closed.inside(posed, points)
        return winding_number(posed, self.body_faces, points) > 0.5

    def hand_distance(self, posed: np.ndarray, points: np.ndarray, hand: str | None = None,
                      surface: surface_queries.TriangleGroups | None = None,
                      upto: float | None = None) -> float:
        """Smallest distance (metres) from ``points`` (hand ``hand``'s posed vertices, when
        named) to the body surface of the posed vertices ``posed``; ``surface``: that surface's
        :meth:`triangle_groups`, when already built for this frame; ``upto`` (``"ray"`` only):
        decided against it only (:meth:`.surface_queries.TriangleGroups.min_distance`)."""
        if self.inside_method == "ray":
            surface = surface if surface is not None else self.triangle_groups(posed)
            order = None
            if hand is not None:
                cache = self.__dict__.setdefault("_hand_groups", {})
                if hand not in cache:
                    cache[hand] = surface_queries.spatial_groups(self.vertices[self.hands[hand]])
                order = cache[hand]
            return surface.min_distance(points, order, upto=upto)
        return float(surface_distance(posed, self.body_faces, points).min())

    def triangle_groups(self, posed: np.ndarray) -> surface_queries.TriangleGroups:
        """The posed body triangles grouped for distance queries (the grouping is the T-pose's)."""
        if "_face_groups" not in self.__dict__:
            self.__dict__["_face_groups"] = surface_queries.spatial_groups(
                self.vertices[self.body_faces].mean(axis=1), 32)
        return surface_queries.TriangleGroups(posed[self.body_faces], self.__dict__["_face_groups"])


def pose_mesh(geo: BodyGeometry, rotations: np.ndarray, root_positions: np.ndarray, offsets: np.ndarray,
              subset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T,V',3) posed vertices (optionally a subset) and (T,22,3) joint positions."""
    world, pos = kinematics.forward_kinematics(rotations, offsets, root_position=root_positions)
    verts = geo.vertices if subset is None else geo.vertices[subset]
    w = geo.weights if subset is None else geo.weights[subset]
    return skin(verts, w, geo.tpose_positions, world, pos), pos


@dataclass
class MeshMeasures:
    inside: dict[str, np.ndarray]       # per limb: (T,) counted penetrating vertices
    counted: dict[str, int]             # per limb: vertices considered (seams excluded)
    hand_distance: dict[str, np.ndarray]  # per hand: (T,) cm to the body surface (0 inside)


def mesh_measures(geo: BodyGeometry, posed: np.ndarray, frames: np.ndarray | None = None,
                  hands_at: dict[str, np.ndarray] | None = None) -> MeshMeasures:
    """Penetration and hand-to-body distance on posed meshes (T,V,3) (all vertices), at
    ``frames``. ``hands_at`` (per hand, a bool per measured frame) limits the hand distance to
    those frames (NaN elsewhere); by default it is measured at every frame."""
    t = posed.shape[0]
    frames = np.arange(t) if frames is None else np.asarray(frames)
    inside = {k: np.zeros(len(frames)) for k in geo.limbs}
    hand = {k: np.full(len(frames), np.nan) for k in geo.hands}
    counted = {k: int((~geo.rest_inside[k]).sum()) for k in geo.limbs}
    all_limb = np.concatenate(list(geo.limbs.values()))
    slot = {int(v): i for i, v in enumerate(all_limb)}
    hand_slots = {k: np.array([slot.get(int(v), -1) for v in idx], dtype=np.int64) for k, idx in geo.hands.items()}
    for i, f in enumerate(frames):
        v = posed[f]
        wn = geo.inside_mask(v, v[all_limb])
        surface = None
        start = 0
        for k, idx in geo.limbs.items():
            part = wn[start:start + len(idx)]
            start += len(idx)
            inside[k][i] = (part & ~geo.rest_inside[k]).sum()
        for k, idx in geo.hands.items():
            if len(idx) == 0 or (hands_at is not None and not hands_at[k][i]):
                continue
            slots = hand_slots[k]
            known = slots >= 0
            if wn[slots[known]].any():
                hand[k][i] = 0.0
            else:
                if surface is None and geo.inside_method == "ray":
                    surface = geo.triangle_groups(v)
                hand[k][i] = 100.0 * geo.hand_distance(v, v[idx], k, surface)
    return MeshMeasures(inside, counted, hand)


def semantic_error(pos_a: np.ndarray, pos_b: np.ndarray) -> float:
    """Row-normalised (L1) joint distance matrices compared with squared L2: per frame the sum
    over the 22×22 entries (:func:`.semantic_inputs.semantic_loss`, the training's L_sem),
    averaged over frames, × 1000. ``pos_a``, ``pos_b``: (T, 22, 3) joint positions."""
    return float(1000.0 * semantic_loss(np.asarray(pos_a, np.float64), np.asarray(pos_b, np.float64)).mean())


def mse(pos: np.ndarray, pos_ref: np.ndarray, height_m: float, local: bool = False) -> float:
    """Squared joint position error summed over x,y,z (cm²) divided by the height (cm), averaged
    over joints and frames; ``local`` aligns the roots first."""
    a, b = 100.0 * pos, 100.0 * pos_ref
    if local:
        a, b = a - a[:, :1], b - b[:, :1]
    return float(((a - b) ** 2).sum(-1).mean() / (100.0 * height_m))


def jitter(pos: np.ndarray, height_m: float) -> float:
    """Mean joint acceleration magnitude (m/frame²) divided by the height (m)."""
    if len(pos) < 3:
        return 0.0
    acc = pos[2:] - 2 * pos[1:-1] + pos[:-2]
    return float(np.linalg.norm(acc, axis=-1).mean() / height_m)


def foot_skate(pos: np.ndarray, floor_margin: float = 0.02) -> float:
    """Mean horizontal speed (cm/frame) of a foot's toe joint while it is on the ground (within
    ``floor_margin`` metres of its lowest height in the clip)."""
    speeds = []
    for j in (J["LeftToeBase"], J["RightToeBase"]):
        y = pos[:, j, 1]
        ground = y <= y.min() + floor_margin
        v = np.linalg.norm(np.diff(pos[:, j, [0, 2]], axis=0), axis=-1)
        on = ground[1:] & ground[:-1]
        if on.any():
            speeds.append(v[on])
    return float(100.0 * np.concatenate(speeds).mean()) if speeds else 0.0
