"""Sampling a source armature's action without changing the scene frame.

Where the armature's pose comes from its active action's F-curves alone, the scene reader
reads the keyframes in bulk (``foreach_get``), evaluates them with
:mod:`..core.fcurve_eval` and poses the bones with :mod:`..core.bone_pose`: a few milliseconds
for a thousand frames, where ``frame_set`` re-evaluates the dependency graph once per frame.
:func:`problem` names whatever this cannot reproduce (constraints, drivers, NLA, an unusual
interpolation or F-curve modifier, object animation under an animated parent, ...); the scene
reader then samples with ``frame_set`` (:func:`frame_set_poses`, also here). Nothing in the
scene is changed (the current frame is restored after ``frame_set``).
"""
from __future__ import annotations

import math
import re

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core import bone_pose
from ..core import fcurve_eval
from ..core.types import CANONICAL_FROM_BLENDER

_TRANSFORMS = ("location", "rotation_quaternion", "rotation_euler", "rotation_axis_angle", "scale")
_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(' + "|".join(_TRANSFORMS) + r")$")
_OBJECT_PATH = re.compile(r"^(" + "|".join(_TRANSFORMS) + r")$")
_CUSTOM_PROPERTY = re.compile(r'^(pose\.bones\["(?:[^"\\]|\\.)*"\])?\["(?:[^"\\]|\\.)*"\]$')
"""Custom properties move nothing by themselves (only through drivers or constraints, which
send the read to ``frame_set`` anyway)."""


def _unescape(name: str) -> str:
    return re.sub(r"\\(.)", r"\1", name)


def _rotation_path(mode: str) -> str:
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


def _animated(idb) -> bool:
    ad = getattr(idb, "animation_data", None)
    return ad is not None and (ad.action is not None or len(ad.drivers) > 0 or len(ad.nla_tracks) > 0)


def _constrained(obj) -> bool:
    return any(c.enabled and c.influence > 0 for c in obj.constraints)


def _channelbag(obj):
    ad = obj.animation_data
    return anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)


def problem(obj) -> str | None:
    """Why ``obj``'s pose cannot be sampled from its action's F-curves alone (None: it can)."""
    found = _check(obj)
    return found if isinstance(found, str) else None


def _check(obj):
    """:func:`problem`'s reason, or else the keys read by :func:`_read_curves`."""
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return "no action"
    if ad.action_slot is None:
        return "the action has no slot for the object"
    if len(ad.drivers):
        return "drivers"
    if _animated(obj.data):
        return "the armature data is animated"
    if len(ad.nla_tracks) or ad.use_tweak_mode:
        return "NLA tracks"
    if ad.action_influence != 1.0 or ad.action_blend_type != "REPLACE" or ad.action_extrapolation != "HOLD":
        return "the action's influence, blending or extrapolation"
    action = ad.action
    if action.use_cyclic:
        return "a cyclic action"
    if len(action.layers) > 1 or any(len(layer.strips) > 1 for layer in action.layers):
        return "several action layers or strips"
    scene = bpy.context.scene
    if scene.render.frame_map_old != scene.render.frame_map_new:
        return "the scene's time remapping"
    if obj.data.pose_position != "POSE":
        return "the armature shows its rest position"
    if _constrained(obj) or any(_constrained(pb) for pb in obj.pose.bones):
        return "constraints"
    for b in obj.data.bones:
        if not b.use_inherit_rotation or b.inherit_scale != "FULL" or not b.use_local_location \
                or b.use_relative_parent:
            return f"bone '{b.name}' has a non-default inheritance"
    parent = obj.parent
    while parent is not None:
        if _animated(parent) or _constrained(parent) or (parent.type == "ARMATURE" and _animated(parent.data)):
            return f"the parent '{parent.name}' moves"
        parent = parent.parent
    bag = _channelbag(obj)
    curves = _read_curves(bag)
    if isinstance(curves, str):
        return curves
    if any(key[0] is None for key in curves[0]):  # the object itself is animated
        delta = (tuple(obj.delta_location), tuple(obj.delta_rotation_euler), tuple(obj.delta_rotation_quaternion),
                 tuple(obj.delta_scale))
        if delta != ((0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0), (1.0,) * 3):
            return "the object's animated transform has delta transforms"
        if abs(np.linalg.det(np.array(obj.matrix_basis))) < 1e-12:
            return "the object's transform is singular"
    return curves


def _read_curves(bag):
    """The transform F-curves' keys, ``(keys, counts, co, interpolation, left, right)`` for
    :func:`..core.fcurve_eval.evaluate` (keys: (bone or None, property, index) per curve), or
    the reason they cannot be evaluated here."""
    fcurves = bag.fcurves if bag is not None else ()
    if any(g.mute for g in (bag.groups if bag is not None else ())):
        return "a muted channel group"
    flags = np.zeros((3, len(fcurves)), dtype=np.int32)  # mute, array index, extrapolation (0: constant)
    if len(fcurves):
        for row, prop in enumerate(("mute", "array_index", "extrapolation")):
            fcurves.foreach_get(prop, flags[row])
    keys, counts, cos, ipos, lefts, rights = [], [], [], [], [], []
    for fc, (mute, index, extrapolation) in zip(fcurves, flags.T):
        path = fc.data_path
        kp = fc.keyframe_points
        n = len(kp)
        if n == 0 or _CUSTOM_PROPERTY.match(path):
            continue
        m = _BONE_PATH.match(path)
        o = None if m else _OBJECT_PATH.match(path)
        if not (m or o):
            return f"an F-curve animates '{path}'"
        if mute:
            return f"the F-curve '{path}' is muted"
        if extrapolation:
            return f"the F-curve '{path}' extrapolates linearly"
        if len(fc.modifiers):
            return f"the F-curve '{path}' has modifiers"
        co, ipo = np.empty(2 * n, dtype=np.float32), np.empty(n, dtype=np.int32)
        kp.foreach_get("interpolation", ipo)
        kp.foreach_get("co", co)
        left = right = co  # unused unless a segment is bezier
        if (ipo[:-1] == fcurve_eval.BEZIER).any():
            left, right = np.empty(2 * n, dtype=np.float32), np.empty(2 * n, dtype=np.float32)
            kp.foreach_get("handle_left", left)
            kp.foreach_get("handle_right", right)
        keys.append((_unescape(m.group(1)), m.group(2), int(index)) if m else (None, o.group(1), int(index)))
        counts.append(n)
        cos.append(co)
        ipos.append(ipo)
        lefts.append(left)
        rights.append(right)
    if keys and not fcurve_eval.supported(np.concatenate(ipos), np.array(counts)):
        return "an F-curve uses an interpolation other than constant, linear or bezier"
    return keys, counts, cos, ipos, lefts, rights


def _evaluate(curves, times: np.ndarray) -> dict[tuple[str | None, str, int], np.ndarray]:
    """The curves of :func:`_read_curves` at ``times``: {(bone or None, property, index): (T,)}."""
    keys, counts, cos, ipos, lefts, rights = curves
    if not keys:
        return {}
    values = fcurve_eval.evaluate(np.array(counts), np.concatenate(cos), times, np.concatenate(ipos),
                                  np.concatenate(lefts), np.concatenate(rights))
    return dict(zip(keys, values))


def _channels(owner, curves: dict, bone: str | None, t: int, mode: str):
    """(T, 3) location, (T, 4) rotation (in ``mode``), (T, 3) scale of a pose bone or object:
    its current values where no F-curve animates them."""
    rot_path = _rotation_path(mode)
    current = {"location": list(owner.location), "scale": list(owner.scale),
               rot_path: list(getattr(owner, rot_path)) + [0.0] * (rot_path == "rotation_euler")}
    out = {}
    for prop, values in current.items():
        arr = np.tile(np.asarray(values, dtype=np.float64), (t, 1))
        for i in range(arr.shape[1]):
            if (bone, prop, i) in curves:
                arr[:, i] = curves[(bone, prop, i)]
        out[prop] = arr
    return out["location"], out[rot_path], out["scale"]


def sample(obj, bones: list, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(T, B, 4, 4) armature-space pose matrices of ``bones`` (parents first) and (T, 4, 4)
    canonical world matrices at scene ``frames``, or None where :func:`problem` finds a reason
    to leave it to ``frame_set``."""
    found = _check(obj)
    if isinstance(found, str):
        return None
    times = np.asarray(frames, dtype=np.float64)
    t = len(times)
    curves = _evaluate(found, times)
    index = {b.name: i for i, b in enumerate(bones)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    rest = np.array([np.array(b.matrix_local, dtype=np.float64) for b in bones])
    pbs = [obj.pose.bones[b.name] for b in bones]
    modes = [pb.rotation_mode for pb in pbs]
    loc, rot, scale = (np.stack(a, axis=1) for a in zip(*(
        _channels(pb, curves, pb.name, t, mode) for pb, mode in zip(pbs, modes))))
    mats = bone_pose.pose_matrices(rest, parents, [b.use_connect for b in bones], loc, rot, scale, modes)
    bpy.context.view_layer.update()  # matrix_world in step with the current transform (as frame_set has it)
    world = np.array(obj.matrix_world, dtype=np.float64)
    if any(key[0] is None for key in curves):  # the object itself is animated
        basis = np.array(obj.matrix_basis, dtype=np.float64)
        above = world @ np.linalg.inv(basis)  # parent · parent inverse: static (see problem)
        o_loc, o_rot, o_scale = _channels(obj, curves, None, t, obj.rotation_mode)
        worlds = above @ bone_pose.channel_matrices(o_loc, o_rot, o_scale, obj.rotation_mode)
    else:
        worlds = np.broadcast_to(world, (t, 4, 4))
    return mats, CANONICAL_FROM_BLENDER @ worlds


# ----------------------------------------------------------------------------- frame by frame


def pose_index(obj, bones: list) -> list[int]:
    """Indices into ``obj.pose.bones`` of ``bones``."""
    names = {pb.name: i for i, pb in enumerate(obj.pose.bones)}
    return [names[b.name] for b in bones]


def set_frame(scene, frame: float) -> None:
    """Go to a fractional scene frame (whole frame and subframe)."""
    whole = math.floor(frame)
    scene.frame_set(int(whole), subframe=float(frame - whole))


READ_CHUNK = 200
"""Frames sampled between two yields of :func:`frame_set_poses` (progress and cancel points of
``scene_reader.iter_read_motion``)."""
_SIMULATIONS = {"CLOTH", "SOFT_BODY", "PARTICLE_SYSTEM", "DYNAMIC_PAINT", "FLUID", "COLLISION"}


def _skin_to_mute(obj) -> list:
    """Armature modifiers (shown in the viewport) of the scene's meshes, switched off while
    ``obj``'s poses are sampled: bone matrices do not depend on them, and deforming skinned
    meshes (the source's own, a target that already has an action) is most of a frame change's
    cost. Meshes that ``obj`` depends on (a constraint target, a parent), linked or overridden
    meshes and meshes with a simulation (whose cache must not be touched) are left alone."""
    needed = {getattr(c, "target", None) for pb in obj.pose.bones for c in pb.constraints}
    needed |= {getattr(c, "target", None) for c in obj.constraints}
    parent = obj.parent
    while parent is not None:
        needed.add(parent)
        parent = parent.parent
    return [m for ob in bpy.context.scene.objects
            if ob.type == "MESH" and ob not in needed and ob.library is None and ob.override_library is None
            and not any(md.type in _SIMULATIONS for md in ob.modifiers)
            for m in ob.modifiers if m.type == "ARMATURE" and m.show_viewport]


def _show(modifiers, on: bool) -> None:
    for m in modifiers:
        m.show_viewport = on


def frame_set_poses(obj, bones: list, frames: np.ndarray):
    """(T, B, 4, 4) pose matrices of ``bones`` and (T, 4, 4) canonical worlds at scene
    ``frames``, sampled by changing the scene frame (a generator: yields ``(frames read,
    frames)`` every :data:`READ_CHUNK` frames; the current frame is restored, also when closed)."""
    scene = bpy.context.scene
    order = pose_index(obj, bones)
    t = len(frames)
    # Raw float32 buffers, filled by foreach_get per frame and converted once at the end
    # (pose_bone.matrix and matrix_world come column-major).
    raw = np.empty((t, len(obj.pose.bones) * 16), dtype=np.float32)
    raw_world = np.empty((t, 16), dtype=np.float32)
    pose_bones = obj.pose.bones
    current = (scene.frame_current, scene.frame_subframe)
    muted = _skin_to_mute(obj)
    try:
        for k, f in enumerate(frames):
            if k % READ_CHUNK == 0:
                _show(muted, False)
            set_frame(scene, float(f))
            pose_bones.foreach_get("matrix", raw[k])
            obj.path_resolve("matrix_world", False).foreach_get(raw_world[k])
            if (k + 1) % READ_CHUNK == 0 and k + 1 < t:
                _show(muted, True)  # between chunks the scene looks as it was
                scene.frame_set(current[0], subframe=current[1])
                yield k + 1, t
    finally:
        _show(muted, True)
        scene.frame_set(current[0], subframe=current[1])
    mats = raw.reshape(t, -1, 4, 4).transpose(0, 1, 3, 2)[:, order].astype(np.float64)
    worlds = CANONICAL_FROM_BLENDER @ raw_world.reshape(t, 4, 4).transpose(0, 2, 1).astype(np.float64)
    return mats, worlds
