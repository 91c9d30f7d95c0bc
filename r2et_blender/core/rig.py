"""Between a rig's bones and the canonical skeleton: build a :class:`~.types.Rig` from an
armature's rest data, turn its bone poses into canonical rotations (reading), and turn canonical
rotations back into bone poses (writing). bpy-free: the Blender layer passes plain arrays.

Bone-level rule (canonical world frame, rotations as quaternions): a bone with rest world
orientation ``R_rest`` and pose world orientation ``R_pose`` has the T-pose-relative world
rotation ``G = R_pose · R_rest⁻¹ · D⁻¹``, where D is the bone's rest→T-pose alignment. Mapped
bones get D from :func:`.tpose.align_to_tpose`; every other bone inherits the D of its nearest
mapped ancestor, so a bone that keeps its rest pose relative to that ancestor shares its G.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from . import kinematics
from . import quaternion as Q
from . import skeleton as S
from .errors import RigError
from .bone_names import normalize_name
from .tpose import TPoseAlignment, align_to_tpose
from .types import Character, Motion, RetargetResult, Rig

J = S.JOINT_INDEX


def world_pose(world_from_armature: np.ndarray, matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical world orientation (quaternions) and head position of bones.

    ``world_from_armature``: (..., 4, 4); ``matrices``: (..., B, 4, 4) armature-space bone
    matrices (Blender ``bone.matrix_local`` or ``pose_bone.matrix``). Scale is stripped.
    Returns ((..., B, 4), (..., B, 3)).
    """
    m = np.asarray(world_from_armature)[..., None, :, :] @ np.asarray(matrices, dtype=np.float64)
    return Q.from_matrix(Q.orthonormalize(m[..., :3, :3])), m[..., :3, 3]


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for b, p in enumerate(parents):
        if p >= 0:
            kids[p].append(b)
    return kids


def _descendants(b: int, kids: list[list[int]], depth: int) -> list[int]:
    out, frontier = [], [b]
    for _ in range(depth):
        frontier = [c for f in frontier for c in kids[f]]
        out.extend(frontier)
    return out


def _hints(bone_names: Sequence[str], parents: np.ndarray, joint_bones: np.ndarray,
           heads: np.ndarray, tails: np.ndarray | None) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """End points of leaf joints and twist hints of the hands, from child bones (or tails)."""
    kids = _children(parents)
    mapped = set(int(b) for b in joint_bones if b >= 0)
    names = [normalize_name(n) for n in bone_names]
    end_points: dict[int, np.ndarray] = {}
    side_vectors: dict[int, np.ndarray] = {}

    def usable(c: int, origin: np.ndarray) -> bool:
        return c not in mapped and not any(w in names[c] for w in ("twist", "share", "ik", "roll")) \
            and np.linalg.norm(heads[c] - origin) > 1e-3

    for j in (J["Head"], J["LeftHand"], J["RightHand"], J["LeftToeBase"], J["RightToeBase"]):
        b = int(joint_bones[j])
        if b < 0:
            continue
        origin = heads[b]
        if j in (J["LeftHand"], J["RightHand"]):
            fingers = [c for c in _descendants(b, kids, 1) if usable(c, origin)]
            middle = [c for c in fingers if "middle" in names[c]]
            pool = middle or [c for c in fingers if "thumb" not in names[c]]
            if pool:
                end_points[j] = heads[pool].mean(axis=0)
            index = [c for c in fingers if "index" in names[c]]
            outer = [c for c in fingers if "pinky" in names[c] or "little" in names[c]] or \
                [c for c in fingers if "ring" in names[c]]
            if index and outer:
                side_vectors[j] = heads[index[0]] - heads[outer[0]]
        else:
            below = [c for c in _descendants(b, kids, 1) if usable(c, origin)]
            if j == J["Head"]:
                below = [c for c in below if "top" in names[c] or "end" in names[c]] or \
                    (below if len(below) == 1 else [])
            if below:
                end_points[j] = heads[below].mean(axis=0)
            elif tails is not None and np.linalg.norm(tails[b] - origin) > 1e-4:
                end_points[j] = tails[b]
    return end_points, side_vectors


def _joint_bones(bone_names: Sequence[str], mapping: dict[str, str]) -> np.ndarray:
    index = {n: i for i, n in enumerate(bone_names)}
    jb = np.full(S.NUM_JOINTS, -1, dtype=np.int64)
    for joint, bone in mapping.items():
        if joint in J and bone in index:
            jb[J[joint]] = index[bone]
    return jb


def _alignment_from(reference_heads: np.ndarray, reference_tails: np.ndarray | None,
                    bone_names, parents, joint_bones) -> TPoseAlignment:
    present = joint_bones >= 0
    pos = np.zeros((S.NUM_JOINTS, 3))
    pos[present] = reference_heads[joint_bones[present]]
    ends, sides = _hints(bone_names, parents, joint_bones, reference_heads, reference_tails)
    return align_to_tpose(pos, present, end_points=ends, side_vectors=sides)


def make_rig(
    name: str,
    bone_names: Sequence[str],
    parents: Sequence[int],
    rest_matrices: np.ndarray,
    world_from_armature: np.ndarray,
    mapping: dict[str, str],
    *,
    rest_tails: np.ndarray | None = None,
    reference_pose: np.ndarray | None = None,
    reference_world: np.ndarray | None = None,
    reference_label: str = "pose",
    preset: str | None = None,
    connected: Sequence[bool] | None = None,
) -> Rig:
    """Build a :class:`Rig` and its T-pose alignment.

    ``rest_matrices``: (B, 4, 4) armature-space rest matrices; ``rest_tails``: (B, 3)
    armature-space rest tails (optional hint for leaf joints); ``world_from_armature``: (4, 4)
    canonical world from armature space. If the rest pose is not a standing humanoid (e.g. a BVH
    skeleton whose rest is a straight line), ``reference_pose`` ((B, 4, 4) armature-space pose
    matrices, e.g. the first frame of its motion, with its own ``reference_world``) is used
    instead; it may hold K candidate poses ((K, B, 4, 4), worlds (K, 4, 4)), of which the one
    closest to standing is taken. Raises :class:`RigError` if none is usable.
    """
    bone_names = list(bone_names)
    parents = np.asarray(parents, dtype=np.int64)
    for b, p in enumerate(parents):
        if p >= b:
            raise ValueError("bones must be listed parents first")
    rest_matrices = np.asarray(rest_matrices, dtype=np.float64)
    w = np.asarray(world_from_armature, dtype=np.float64)
    rest_rot, rest_heads = world_pose(w, rest_matrices)
    tails_w = None
    if rest_tails is not None:
        tails_w = (w @ np.c_[np.asarray(rest_tails, dtype=np.float64), np.ones(len(bone_names))].T).T[:, :3]
    joint_bones = _joint_bones(bone_names, mapping)
    align = _alignment_from(rest_heads, tails_w, bone_names, parents, joint_bones)
    label = "rest"
    bone_delta = None  # world rotation from rest to the reference pose, per bone
    rest_align = align
    if not align.is_standing_reference():
        if reference_pose is None:
            raise RigError(
                f"'{name}': the rest pose is not a standing humanoid (spine up, legs down);"
                " pose it in a T- or A-pose or give a motion frame as reference"
            )
        poses = np.asarray(reference_pose, dtype=np.float64)
        worlds = w if reference_world is None else np.asarray(reference_world, dtype=np.float64)
        if poses.ndim == 3:
            poses = poses[None]
        worlds = np.broadcast_to(worlds, (len(poses), 4, 4))
        best = None
        for k in range(len(poses)):
            ref_rot, ref_heads = world_pose(worlds[k], poses[k])
            cand = _alignment_from(ref_heads, None, bone_names, parents, joint_bones)
            if best is None or cand.standing_score() < best[0].standing_score():
                best = (cand, ref_rot, k)
        align, ref_rot, k = best
        if not align.is_standing_reference():
            what = f"the {reference_label}" if len(poses) == 1 else f"the best of {len(poses)} {reference_label}"
            raise RigError(
                f"'{name}': neither the rest pose ({rest_align.standing_problem()}) nor {what} "
                f"({align.standing_problem()}) is a standing humanoid, so its T-pose is unknown: give a "
                "T- or A-pose rest, or a motion with a frame that stands (spine up, thighs down)"
            )
        bone_delta = Q.multiply(ref_rot, Q.inverse(rest_rot))
        label = reference_label if len(poses) == 1 else f"{reference_label} {k}"

    alignment = Q.identity((len(bone_names),))
    for b in range(len(bone_names)):
        joint = np.flatnonzero(joint_bones == b)
        if joint.size:
            e = align.joint_alignment[joint[0]]
            alignment[b] = e if bone_delta is None else Q.multiply(e, bone_delta[b])
        elif parents[b] >= 0:
            alignment[b] = alignment[parents[b]]
    return Rig(
        name=name,
        bone_names=bone_names,
        parents=parents,
        rest_rotations=rest_rot,
        rest_heads=rest_heads,
        rest_matrices=rest_matrices,
        world_from_armature=w,
        joint_bones=joint_bones,
        alignment=Q.normalize(alignment),
        tpose_offsets=align.tpose_offsets,
        tpose_positions=align.tpose_positions,
        mapping={k: v for k, v in mapping.items() if k in J},
        preset=preset,
        reference=label,
        connected=None if connected is None else np.asarray(connected, dtype=bool),
    )


def rebind(template: Rig, rest_matrices: np.ndarray, world_from_armature: np.ndarray, name: str | None = None) -> Rig:
    """The template's T-pose on another armature with the same bones (names, hierarchy, offsets)
    but possibly other rest orientations (e.g. BVH leaf bones, which the importer orients per
    file): each bone keeps the template's T-pose world orientation T = D · R_rest, so
    D_new = D_template · R_rest,template · R_rest,new⁻¹."""
    rest_rot, rest_heads = world_pose(world_from_armature, rest_matrices)
    d = Q.multiply(Q.multiply(template.alignment, template.rest_rotations), Q.inverse(rest_rot))
    return Rig(
        name=name or template.name, bone_names=list(template.bone_names), parents=template.parents.copy(),
        rest_rotations=rest_rot, rest_heads=rest_heads, rest_matrices=np.asarray(rest_matrices, np.float64),
        world_from_armature=np.asarray(world_from_armature, np.float64), joint_bones=template.joint_bones.copy(),
        alignment=Q.normalize(d), tpose_offsets=template.tpose_offsets.copy(),
        tpose_positions=template.tpose_positions.copy(), mapping=dict(template.mapping), preset=template.preset,
        reference=f"template {template.name}", connected=None if template.connected is None else template.connected.copy(),
    )


def bone_tpose_rotations(rig: Rig, pose_rotations: np.ndarray) -> np.ndarray:
    """T-pose-relative world rotations G = R_pose · R_rest⁻¹ · D⁻¹ of every bone.

    ``pose_rotations``: (T, B, 4) canonical world bone orientations. Returns (T, B, 4).
    """
    return Q.multiply(Q.multiply(pose_rotations, Q.inverse(rig.rest_rotations)), Q.inverse(rig.alignment))


def extra_bones(rig: Rig) -> list[int]:
    """Bones outside the 22 that sit below a mapped joint (fingers, twist bones, ...)."""
    mapped = set(int(b) for b in rig.joint_bones if b >= 0)
    below = np.zeros(len(rig.bone_names), dtype=bool)
    for b, p in enumerate(rig.parents):
        below[b] = p >= 0 and (below[p] or int(p) in mapped)
    return [b for b in range(len(rig.bone_names)) if below[b] and b not in mapped]


def motion_from_pose(rig: Rig, pose_rotations: np.ndarray, pose_heads: np.ndarray, *, fps: float,
                     name: str = "motion", frame_start: float = 1.0, extras: bool = True) -> Motion:
    """Canonical motion from per-frame bone poses.

    ``pose_rotations``: (T, B, 4) canonical world orientations; ``pose_heads``: (T, B, 3) world
    head positions (metres). Joints the rig lacks get identity local rotations.
    """
    g = bone_tpose_rotations(rig, pose_rotations)
    t = g.shape[0]
    world = np.empty((t, S.NUM_JOINTS, 4))
    for j in range(S.NUM_JOINTS):
        b = rig.joint_bones[j]
        world[:, j] = g[:, b] if b >= 0 else world[:, S.PARENTS[j]]
    local = kinematics.local_from_world(world)
    root = pose_heads[:, rig.joint_bones[0]]
    extra: dict[str, np.ndarray] = {}
    if extras:
        for b in extra_bones(rig):
            p = rig.parents[b]
            extra[normalize_name(rig.bone_names[b])] = Q.multiply(Q.inverse(g[:, p]), g[:, b])
    return Motion(name=name, rotations=Q.normalize(local), root_positions=root, fps=fps,
                  offsets=rig.tpose_offsets.copy(), extra_rotations=extra, frame_start=frame_start)


def pose_from_result(rig: Rig, rotations: np.ndarray, root_positions: np.ndarray,
                     extra_rotations: dict[str, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bone poses that realise canonical rotations on a rig (the inverse of :func:`motion_from_pose`).

    Returns ``(basis, root_location, pose_rotations, written)``: (T, B, 4) local rotations for
    Blender's ``rotation_quaternion`` (relative to each bone's rest, in its parent's posed frame);
    (T, 3) the ``location`` of the root-motion bone (:func:`root_motion_bone`, in its rest frame,
    armature units); (T, B, 4) the resulting canonical world orientations; (B,) bool, bones
    driven by the motion (the others stay at rest). Assumes the usual inheritance (rotation and
    location inherited from the parent).
    """
    extra_rotations = extra_rotations or {}
    world22 = kinematics.world_from_local(rotations)
    t = rotations.shape[0]
    nb = len(rig.bone_names)
    parents = np.asarray(rig.parents)
    rr, d = rig.rest_rotations, rig.alignment
    rr_inv = Q.inverse(rr)
    joint_of = {int(b): j for j, b in enumerate(rig.joint_bones) if b >= 0}
    keys = [normalize_name(n) for n in rig.bone_names]
    # Per bone, how its world orientation follows (constant factors folded once):
    # a mapped joint: W_j · (D · R_rest); an extra bone: W_parent · (R_rest,p⁻¹ D_p⁻¹) · E · (D · R_rest);
    # any other bone keeps its rest pose relative to its parent: W_parent · (R_rest,p⁻¹ · R_rest).
    joint_const = Q.multiply(d, rr)
    up_const = Q.multiply(rr_inv, Q.inverse(d))  # bone's world → its G (T-pose relative)
    child_const = Q.multiply(rr_inv[np.maximum(parents, 0)], rr)
    kind = np.array([0 if b in joint_of else 1 if parents[b] >= 0 and keys[b] in extra_rotations
                     else 2 if parents[b] >= 0 else 3 for b in range(nb)])
    depth = np.zeros(nb, dtype=np.int64)
    for b in range(nb):
        depth[b] = depth[parents[b]] + 1 if parents[b] >= 0 else 0
    pose = np.empty((t, nb, 4))
    written = kind <= 1
    for level in range(int(depth.max()) + 1 if nb else 0):  # parents before children, a level at a time
        at = depth == level
        js = np.flatnonzero(at & (kind == 0))
        if js.size:
            pose[:, js] = Q.multiply(world22[:, [joint_of[int(b)] for b in js]], joint_const[js])
        es = np.flatnonzero(at & (kind == 1))
        if es.size:
            gp = Q.multiply(pose[:, parents[es]], up_const[parents[es]])
            extra = np.stack([extra_rotations[keys[b]] for b in es], axis=1)
            pose[:, es] = Q.multiply(Q.multiply(gp, extra), joint_const[es])
        cs = np.flatnonzero(at & (kind == 2))
        if cs.size:
            pose[:, cs] = Q.multiply(pose[:, parents[cs]], child_const[cs])
        roots = np.flatnonzero(at & (kind == 3))
        pose[:, roots] = rr[roots]
    # Local rotations: R_rest⁻¹ · R_rest,p · W_p⁻¹ · W (a root: R_rest⁻¹ · W).
    has_parent = parents >= 0
    rel_const = np.where(has_parent[:, None], Q.multiply(rr_inv, rr[np.maximum(parents, 0)]), rr_inv)
    parent_inv = np.where(has_parent[None, :, None], Q.inverse(pose[:, np.maximum(parents, 0)]), Q.identity(()))
    basis = Q.multiply(Q.multiply(rel_const, parent_inv), pose)
    hips = rig.joint_bones[0]
    mover = root_motion_bone(rig)
    arm_from_world = np.linalg.inv(rig.world_from_armature)
    heads_arm = (np.c_[root_positions, np.ones(t)] @ arm_from_world.T)[:, :3]
    # The mover keeps its rest orientation (it is the hips or an unposed ancestor of it), so the
    # hips head moves by the mover's displacement: loc = R_rest⁻¹ (head − rest head of the hips).
    rest_rot = rig.rest_matrices[mover][:3, :3]
    location = (heads_arm - rig.rest_matrices[hips][:3, 3]) @ rest_rot
    return Q.normalize(basis), location, Q.normalize(pose), written


def root_motion_bone(rig: Rig) -> int:
    """The bone that carries root translation: the hips, or if the hips bone is connected to its
    parent (it cannot translate), its nearest unconnected ancestor. Raises RigError if none."""
    b = int(rig.joint_bones[0])
    if rig.connected is None:
        return b
    hips = b
    while rig.connected[b]:
        b = int(rig.parents[b])
        if b < 0:
            raise RigError(f"'{rig.name}': the hips bone '{rig.bone_names[hips]}' and all its parents are "
                           "connected bones, which cannot move; disconnect the hips to receive root motion")
    if b != hips and rig.joint_bones.tolist().count(b):
        raise RigError(f"'{rig.name}': the hips bone is connected to a mapped bone; it cannot receive root motion")
    return b


def tpose_vertices(rig: Rig, vertices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Linear-blend-skin rest-pose vertices into the canonical T-pose.

    ``vertices``: (V, 3) rest positions, canonical world frame, metres; ``weights``: (V, 22).
    """
    present = rig.joint_bones >= 0
    out = np.zeros_like(vertices, dtype=np.float64)
    for j in np.flatnonzero(present & (weights.sum(axis=0) > 0)):
        b = rig.joint_bones[j]
        rows = np.flatnonzero(weights[:, j])  # a joint moves only the vertices it weighs
        moved = Q.rotate(rig.alignment[b], vertices[rows] - rig.rest_heads[b]) + rig.tpose_positions[j]
        out[rows] += weights[rows, j:j + 1] * moved
    return out


def merge_weights(rig: Rig, bone_weights: np.ndarray, deform: np.ndarray | None = None) -> np.ndarray:
    """Merge per-bone skin weights onto the 22 joints by walking each bone up its parents to the
    nearest mapped joint (bones above the hips go to the hips). ``bone_weights``: (V, B).
    Returns (V, 22) with rows normalised (rows without any weight stay zero).
    """
    nb = len(rig.bone_names)
    joint_of_bone = np.zeros(nb, dtype=np.int64)
    mapped = {int(b): j for j, b in enumerate(rig.joint_bones) if b >= 0}
    for b in range(nb):
        p = rig.parents[b]
        joint_of_bone[b] = mapped.get(b, joint_of_bone[p] if p >= 0 else 0)
    w = np.asarray(bone_weights, dtype=np.float64)
    if deform is not None:
        w = w * np.asarray(deform, dtype=bool)[None, :]
    onto = np.zeros((nb, S.NUM_JOINTS))
    onto[np.arange(nb), joint_of_bone] = 1.0
    out = w @ onto  # each bone's column summed onto its joint
    total = out.sum(axis=1, keepdims=True)
    np.divide(out, total, out=out, where=total > 0)
    return out.astype(np.float32)


def make_character(rig: Rig, vertices=None, faces=None, bone_weights=None, deform=None) -> Character:
    """A :class:`Character` from a rig and (optionally) its rest mesh in the canonical world frame."""
    if vertices is None:
        return Character(name=rig.name, offsets=rig.tpose_offsets.copy(), present=rig.present.copy(), rig=rig)
    weights = merge_weights(rig, bone_weights, deform)
    unweighted = weights.sum(axis=1) == 0
    if unweighted.all():
        raise RigError(f"'{rig.name}': the mesh has no skin weights on the armature's deform bones")
    weights[unweighted, 0] = 1.0  # unweighted vertices stay with the hips
    verts = tpose_vertices(rig, np.asarray(vertices, dtype=np.float64), weights)
    return Character(
        name=rig.name, offsets=rig.tpose_offsets.copy(), present=rig.present.copy(),
        vertices=verts.astype(np.float32), faces=np.asarray(faces, dtype=np.int32), weights=weights, rig=rig,
    )


def retarget_pose_check(result: RetargetResult) -> None:
    """Sanity check of a method's output shapes (raises ValueError)."""
    t = result.rotations.shape[0]
    if result.rotations.shape != (t, S.NUM_JOINTS, 4) or result.root_positions.shape != (t, 3):
        raise ValueError("RetargetResult arrays have the wrong shapes")
