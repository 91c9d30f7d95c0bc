"""Key writer: a :class:`RetargetResult` becomes a new Action on the target armature.

Blender 5 slotted actions: one slot for the target object, its channelbag, F-curves filled in
bulk with ``keyframe_points.add`` + ``foreach_set`` (never ``keyframe_insert``). Quaternion and
Euler curves are made continuous before writing. The target's previous action is kept (fake
user) and reassigned if writing fails; the source action is never touched.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core import quaternion as Q
from ..core import rig as rig_mod
from ..core.types import RetargetResult, Rig

_LINEAR = 1  # index of 'LINEAR' in the keyframe interpolation enum


@dataclass
class WriteReport:
    action: "bpy.types.Action"
    previous_action: "bpy.types.Action | None"
    frames: int
    bones_keyed: int
    keys: int


def _fcurve(channelbag, path: str, index: int, group: str, frames: np.ndarray, values: np.ndarray) -> int:
    fc = channelbag.fcurves.new(path, index=index, group_name=group)
    n = len(frames)
    fc.keyframe_points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    fc.keyframe_points.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.int32))
    fc.update()
    return n


def _rotation_channels(mode: str, quats: np.ndarray) -> tuple[str, np.ndarray]:
    """Channels for a pose bone's rotation mode. ``quats``: (T, 4)."""
    if mode == "QUATERNION":
        return "rotation_quaternion", Q.make_continuous(quats, axis=0)
    if mode == "AXIS_ANGLE":
        axis, angle = Q.to_axis_angle(Q.make_continuous(quats, axis=0))
        return "rotation_axis_angle", np.concatenate([angle[:, None], axis], axis=1)
    euler = Q.matrix_to_euler(Q.to_matrix(quats), mode)
    return "rotation_euler", Q.euler_make_continuous(euler, mode, axis=0)


def write_result(target_obj, rig: Rig, result: RetargetResult, *, action_name: str,
                 frame_start: float = 1.0, scene_fps: float | None = None) -> WriteReport:
    """Write ``result`` as a new action on ``target_obj`` (an armature read into ``rig``).

    Keys are placed by time: sample k lands on frame ``frame_start + k · scene_fps / result.fps``.
    Bones driven by the result get rotation keys (the hips, or its nearest unconnected ancestor
    if the hips bone is connected, also location keys); every other bone gets one key at its rest
    pose, so the shown pose is exactly the computed one.
    """
    basis, location, _, written = rig_mod.pose_from_result(
        rig, result.rotations, result.root_positions, result.extra_rotations)
    scene = bpy.context.scene
    scene_fps = scene_fps or scene.render.fps / scene.render.fps_base
    t = result.num_frames
    frames = frame_start + np.arange(t) * (scene_fps / result.fps)
    mover = rig.bone_names[rig_mod.root_motion_bone(rig)]

    ad = target_obj.animation_data or target_obj.animation_data_create()
    previous = ad.action
    previous_slot = ad.action_slot if previous is not None else None
    action = bpy.data.actions.new(action_name)
    keys = 0
    try:
        slot = action.slots.new(id_type="OBJECT", name=target_obj.name)
        channelbag = anim_utils.action_ensure_channelbag_for_slot(action, slot)
        rest = np.array([frames[0]])
        for b, name in enumerate(rig.bone_names):
            pb = target_obj.pose.bones[name]
            base = f'pose.bones["{bpy.utils.escape_identifier(name)}"]'
            if written[b]:
                path, values = _rotation_channels(pb.rotation_mode, basis[:, b])
                for i in range(values.shape[1]):
                    keys += _fcurve(channelbag, f"{base}.{path}", i, name, frames, values[:, i])
            else:
                path, values = _rotation_channels(pb.rotation_mode, Q.identity((1,)))
                for i in range(values.shape[1]):
                    keys += _fcurve(channelbag, f"{base}.{path}", i, name, rest, values[:, i])
            loc = location if name == mover else np.zeros((1, 3))
            loc_frames = frames if name == mover else rest
            for i in range(3):
                keys += _fcurve(channelbag, f"{base}.location", i, name, loc_frames, loc[:, i])
        if previous is not None:
            previous.use_fake_user = True
        ad.action = action
        ad.action_slot = slot
    except Exception:
        ad.action = previous
        if previous is not None and previous_slot is not None:
            ad.action_slot = previous_slot
        bpy.data.actions.remove(action)
        raise
    return WriteReport(action=action, previous_action=previous, frames=t,
                       bones_keyed=int(written.sum()), keys=keys)
