"""Scene reader: Blender armatures and meshes → :class:`Rig`, :class:`Motion`, :class:`Character`.

The only place where rigs are read. Everything returned is in the canonical world frame
(Y-up, front +Z, metres): object transforms (location, rotation, a 0.01 scale of centimetre
rigs) are applied to the data read, never to the user's objects. The scene is left as it was
(the current frame is restored).
"""
from __future__ import annotations

import functools
import math

import bmesh
import bpy
import numpy as np

from ..core import bvh_check
from ..core import mapping as mapping_mod
from ..core import rig as rig_mod
from ..core.errors import MappingError, MotionError, RigError
from ..core.types import CANONICAL_FROM_BLENDER, Character, Motion, Rig
from . import action_sampler
from .action_sampler import READ_CHUNK, frame_set_poses  # noqa: F401  (the reader's public names)
from .action_sampler import pose_index as _pose_index
from .action_sampler import set_frame as _set_frame

MAX_FRAMES = bvh_check.MAX_FRAMES
"""Longest motion read in one go (frames)."""


def _matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def ordered_bones(arm_obj) -> list:
    """The armature's bones, parents before children."""
    out, stack = [], [b for b in arm_obj.data.bones if b.parent is None][::-1]
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(list(b.children)[::-1])
    return out


def bone_list(arm_obj) -> list[tuple[str, str | None]]:
    return [(b.name, b.parent.name if b.parent else None) for b in ordered_bones(arm_obj)]


def _check_armature(obj, role: str) -> None:
    if obj is None:
        raise RigError(f"No {role} armature given")
    if obj.type != "ARMATURE":
        raise RigError(f"The {role} '{obj.name}' is a {obj.type.lower()}, not an armature")
    if len(obj.data.bones) == 0:
        raise RigError(f"The {role} armature '{obj.name}' has no bones")


def world_from_armature(obj) -> np.ndarray:
    return CANONICAL_FROM_BLENDER @ _matrix(obj.matrix_world)


def _pose_matrices(obj, order: list[int]) -> np.ndarray:
    n = len(obj.pose.bones)
    buf = np.empty(n * 16, dtype=np.float32)
    obj.pose.bones.foreach_get("matrix", buf)
    return buf.reshape(n, 4, 4).transpose(0, 2, 1)[order].astype(np.float64)


def action_has_keys(action) -> bool:
    """Whether any F-curve of the action (any layer, strip and slot) has a keyframe."""
    for layer in action.layers:
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                if any(len(fc.keyframe_points) for fc in bag.fcurves):
                    return True
    return False


def action_range(obj) -> tuple[float, float]:
    """(first, last) scene frame of the object's action; MotionError for no action or an action
    without keyframes (it would give a 1-frame result of the rest pose)."""
    action = obj.animation_data.action if obj.animation_data else None
    if action is None:
        raise MotionError(f"The source '{obj.name}' has no action to retarget")
    if not action_has_keys(action):
        raise MotionError(f"The action '{action.name}' of '{obj.name}' has no keyframes; nothing to retarget")
    start, end = action.frame_range
    if not (math.isfinite(start) and math.isfinite(end)):
        raise MotionError(f"The action '{action.name}' of '{obj.name}' has no finite frame range")
    return float(start), float(end)


def _check_finite(obj, bones, frames, mats: np.ndarray, worlds: np.ndarray) -> None:
    """MotionError naming the first bone and frame whose pose (or the object transform) is not
    finite: a NaN or infinite key, which would otherwise break the maths far downstream."""
    bad_world = ~np.isfinite(worlds).reshape(len(worlds), -1).all(axis=1)
    bad = ~np.isfinite(mats).reshape(mats.shape[0], mats.shape[1], -1).all(axis=2)
    if not (bad.any() or bad_world.any()):
        return
    k_bone = int(np.argwhere(bad.any(axis=1))[0][0]) if bad.any() else len(frames)
    k_world = int(np.argwhere(bad_world)[0][0]) if bad_world.any() else len(frames)
    if k_world < k_bone:
        raise MotionError(f"The source '{obj.name}': its object transform is not finite (NaN or inf) "
                          f"at frame {frames[k_world]:g}")
    b = int(np.argwhere(bad[k_bone])[0][0])
    raise MotionError(f"The source '{obj.name}': bone '{bones[b].name}' is not finite (NaN or inf) "
                      f"at frame {frames[k_bone]:g}; fix or delete that key")


def read_rig(obj, *, mapping: mapping_mod.BoneMapping | None = None,
             overrides: dict[str, str | None] | None = None, role: str = "target",
             reference_frame: float | None = None) -> Rig:
    """Read an armature's rest data and find its canonical T-pose.

    If the rest pose is not a standing humanoid, the pose at ``reference_frame`` (sources: the
    first frame of their action) or else the current pose is the reference; when that is no
    standing humanoid either (a BVH target whose first frame bends or lies), the frame of the
    armature's own action closest to standing (up to 64 evenly spaced frames) is.
    """
    _check_armature(obj, role)
    bones = ordered_bones(obj)
    mapping, parents, rest, tails = _rest_data(obj, bones, mapping, overrides, role)
    w = world_from_armature(obj)
    scene = bpy.context.scene
    current = (scene.frame_current, scene.frame_subframe)
    ref_pose = ref_world = None
    label = "current pose"
    try:
        if reference_frame is not None:
            _set_frame(scene, reference_frame)
            label = f"pose at frame {reference_frame:g}"
        bpy.context.view_layer.update()
        ref_pose = _pose_matrices(obj, _pose_index(obj, bones))
        ref_world = world_from_armature(obj)
    finally:
        if reference_frame is not None:
            scene.frame_set(current[0], subframe=current[1])
    make = functools.partial(rig_mod.make_rig, obj.name, [b.name for b in bones], parents, rest, w, mapping.joints,
                             rest_tails=tails, preset=mapping.preset, connected=[b.use_connect for b in bones])
    try:
        return make(reference_pose=ref_pose, reference_world=ref_world, reference_label=label)
    except RigError:
        action = obj.animation_data.action if obj.animation_data else None
        if reference_frame is not None or action is None or not action_has_keys(action):
            raise
    frames, mats, worlds = _sample_poses(obj, bones, *action.frame_range)
    rig = make(reference_pose=mats, reference_world=worlds, reference_label=f"frames of '{action.name}'")
    tail = rig.reference.rsplit(" ", 1)[-1]
    k = int(tail) if tail.isdigit() and len(frames) > 1 else 0
    rig.reference = f"frame {frames[k]:g} of '{action.name}'"
    return rig


def _sample_poses(obj, bones, start: float, end: float, count: int = 64):
    """(frames, (K, B, 4, 4) pose matrices, (K, 4, 4) canonical worlds) at up to ``count``
    evenly spaced frames from ``start`` to ``end``; the current frame is restored."""
    scene = bpy.context.scene
    current = (scene.frame_current, scene.frame_subframe)
    frames = np.unique(np.linspace(start, end, count).round())
    order = _pose_index(obj, bones)
    mats, worlds = [], []
    try:
        for f in frames:
            _set_frame(scene, float(f))
            mats.append(_pose_matrices(obj, order))
            worlds.append(world_from_armature(obj))
    finally:
        scene.frame_set(current[0], subframe=current[1])
    return frames, np.array(mats), np.array(worlds)


def _rest_data(obj, bones, mapping, overrides, role):
    """Mapping (detected unless given), parent indices, rest matrices and rest tails."""
    if mapping is None:
        pairs = [(b.name, b.parent.name if b.parent else None) for b in bones]
        try:
            mapping = mapping_mod.detect_mapping(pairs, overrides=overrides)
        except MappingError as exc:
            raise MappingError(f"{role} '{obj.name}': {exc}") from None
    index = {b.name: i for i, b in enumerate(bones)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    rest = np.array([_matrix(b.matrix_local) for b in bones])
    tails = np.array([list(b.tail_local) for b in bones], dtype=np.float64)
    return mapping, parents, rest, tails


def sample_frames(start: float, end: float, scene_fps: float, fps: float | None) -> np.ndarray:
    """Scene frames at which a motion from ``start`` to ``end`` is sampled at ``fps``
    (default: the scene's rate). Sampling is by time, so fractional keys (glTF) are honoured."""
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise MotionError(f"The sampling rate must be a positive number of frames per second, got {fps}")
    if not (math.isfinite(scene_fps) and scene_fps > 0):
        raise MotionError(f"The scene's frame rate {scene_fps} is not a positive number")
    fps = scene_fps if fps is None else fps
    step = scene_fps / fps
    count = int(math.floor((end - start) / step + 1e-3)) + 1  # keys are float32
    if count > MAX_FRAMES:
        raise MotionError(f"The action is {count} frames long; at most {MAX_FRAMES} frames can be retargeted at once")
    return start + step * np.arange(count)


def read_motion(obj, rig: Rig | None = None, *, fps: float | None = None,
                frame_range: tuple[float, float] | None = None, extras: bool = True,
                mapping: mapping_mod.BoneMapping | None = None, bulk: bool = True) -> tuple[Motion, Rig]:
    """Read a source armature's action as a canonical :class:`Motion` (and its :class:`Rig`).

    The action itself is only evaluated, never modified (``bulk``: see :func:`iter_read_motion`).
    """
    steps = iter_read_motion(obj, rig, fps=fps, frame_range=frame_range, extras=extras, mapping=mapping,
                             bulk=bulk)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def iter_read_motion(obj, rig: Rig | None = None, *, fps: float | None = None,
                     frame_range: tuple[float, float] | None = None, extras: bool = True,
                     mapping: mapping_mod.BoneMapping | None = None, bulk: bool = True):
    """:func:`read_motion` as a generator: yields ``(frames read, frames)`` every
    :data:`READ_CHUNK` frames and returns ``(Motion, Rig)``. Closing it early leaves the scene as
    it was (current frame restored).

    ``bulk``: where the pose comes from the action's F-curves alone, evaluate them in bulk
    without changing the frame (:mod:`.action_sampler`); otherwise, or when ``bulk`` is False,
    sample frame by frame (:func:`frame_set_poses`)."""
    _check_armature(obj, "source")
    start, end = frame_range or action_range(obj)
    scene = bpy.context.scene
    scene_fps = scene.render.fps / scene.render.fps_base
    frames = sample_frames(start, end, scene_fps, fps)
    t = len(frames)
    bones = ordered_bones(obj)
    fast = action_sampler.sample(obj, bones, frames) if bulk else None
    mats, worlds = fast if fast is not None else (yield from frame_set_poses(obj, bones, frames))
    _check_finite(obj, bones, frames, mats, worlds)
    if rig is None:
        # A rest pose that is no standing humanoid (BVH straight-line rests): the frame of the
        # action closest to standing defines the T-pose (up to 64 frames evenly spaced are tried).
        pick = np.unique(np.linspace(0, t - 1, min(t, 64)).round().astype(int))
        rig = _read_rig_with_reference(obj, bones, mapping, mats[pick], worlds[pick], frames[pick])
    else:
        order_map = {b.name: i for i, b in enumerate(ordered_bones(obj))}
        sel = [order_map[n] for n in rig.bone_names]
        mats = mats[:, sel]
    rots, heads = rig_mod.world_pose(worlds, mats)
    action = obj.animation_data.action
    motion = rig_mod.motion_from_pose(rig, rots, heads, fps=fps or scene_fps, name=action.name,
                                      frame_start=start, extras=extras)
    return motion, rig


def _read_rig_with_reference(obj, bones, mapping, mats, worlds, frames) -> Rig:
    mapping, parents, rest, tails = _rest_data(obj, bones, mapping, None, "source")
    rig = rig_mod.make_rig(obj.name, [b.name for b in bones], parents, rest, worlds[0], mapping.joints,
                           rest_tails=tails, reference_pose=mats, reference_world=worlds,
                           reference_label="sampled frames", preset=mapping.preset,
                           connected=[b.use_connect for b in bones])
    if rig.reference.startswith("sampled frames"):
        tail = rig.reference.rsplit(" ", 1)[-1]
        rig.reference = f"frame {frames[int(tail) if tail.isdigit() else 0]:g}"
    return rig


def skinned_meshes(arm_obj) -> list:
    """Mesh objects deformed by the armature (Armature modifier or armature parenting)."""
    out = []
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH":
            continue
        uses = any(m.type == "ARMATURE" and m.object == arm_obj for m in ob.modifiers)
        if uses or (ob.parent == arm_obj and ob.parent_type == "ARMATURE"):
            out.append(ob)
    return out


def _mesh_arrays(mesh_obj, rig: Rig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    me = mesh_obj.data
    n = len(me.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    m = CANONICAL_FROM_BLENDER @ _matrix(mesh_obj.matrix_world)
    verts = (np.c_[co.reshape(n, 3).astype(np.float64), np.ones(n)] @ m.T)[:, :3]
    me.calc_loop_triangles()
    tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    return verts, tri.reshape(-1, 3), _skin_weights(mesh_obj, rig.bone_names)


def _skin_weights(mesh_obj, bone_names) -> np.ndarray:
    """(V, B) float32 vertex-group weights of the groups named like ``bone_names`` (other groups
    ignored). Blender has no bulk access to vertex-group weights, so the (group, weight) pairs
    are gathered in one pass over the vertices and scattered with numpy; the pass goes over a
    bmesh's deform layer (each vertex's weights as two lists), which with the conversion takes
    less than half the time of ``MeshVertex.groups`` (a Python object per weight)."""
    me = mesh_obj.data
    n, nb = len(me.vertices), len(bone_names)
    names = {name: i for i, name in enumerate(bone_names)}
    groups = mesh_obj.vertex_groups
    bone_of_group = np.full(max((g.index for g in groups), default=-1) + 1, -1, dtype=np.int64)
    for g in groups:
        if g.name in names:
            bone_of_group[g.index] = names[g.name]
    weights = np.zeros((n, nb), dtype=np.float32)
    if not (bone_of_group >= 0).any() or n == 0:
        return weights
    counts, group, value = [], [], []
    add_count, add_groups, add_values = counts.append, group.extend, value.extend
    bm = bmesh.new()
    try:
        bm.from_mesh(me)
        layer = bm.verts.layers.deform.active
        if layer is None:
            return weights
        for v in bm.verts:
            dv = v[layer]
            add_count(len(dv))
            add_groups(dv.keys())  # keys and values in the same (stored) order
            add_values(dv.values())
    finally:
        bm.free()
    if not group:
        return weights
    rows = np.repeat(np.arange(n), counts)
    group_arr = np.asarray(group, dtype=np.int64)
    valid = group_arr < len(bone_of_group)
    bone = np.full(len(group_arr), -1, dtype=np.int64)
    bone[valid] = bone_of_group[group_arr[valid]]
    keep = bone >= 0
    flat = np.bincount(rows[keep] * nb + bone[keep], weights=np.asarray(value, dtype=np.float32)[keep],
                       minlength=n * nb)
    return flat.reshape(n, nb).astype(np.float32)


def read_character(obj, *, rig: Rig | None = None, meshes: list | None = None,
                   require_mesh: bool = False, mapping: mapping_mod.BoneMapping | None = None) -> Character:
    """Read a target armature and its skinned mesh(es) as a canonical :class:`Character`."""
    _check_armature(obj, "target")
    rig = rig or read_rig(obj, mapping=mapping, role="target")
    meshes = skinned_meshes(obj) if meshes is None else meshes
    if not meshes:
        if require_mesh:
            raise RigError(f"The target '{obj.name}' has no mesh deformed by it")
        return rig_mod.make_character(rig)
    verts, faces, weights = [], [], []
    offset = 0
    for ob in meshes:
        v, f, w = _mesh_arrays(ob, rig)
        if not w.any():
            raise RigError(f"The mesh '{ob.name}' has no skin weights for the bones of '{obj.name}'")
        verts.append(v)
        faces.append(f + offset)
        weights.append(w)
        offset += len(v)
    deform = np.array([obj.data.bones[n].use_deform for n in rig.bone_names])
    return rig_mod.make_character(rig, np.concatenate(verts), np.concatenate(faces),
                                  np.concatenate(weights), deform)
