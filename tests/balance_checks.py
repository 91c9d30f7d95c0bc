"""Checks shared by the balance-slider tests: the keys a re-blend must write."""
from __future__ import annotations

import importlib

import numpy as np

TOL = 1e-5  # keys and cached intermediates are float32


def _ext(installed_extension, sub):
    return importlib.import_module(f"{installed_extension.__name__}.{sub}")


def _expected_keys(ext, tgt, cache, rotations) -> dict:
    """Rotation keys the key writer would write for ``rotations`` on the bones a re-blend moves,
    computed with the full rig of the target (not the cached part of it)."""
    import bpy

    key_writer = _ext(ext, "blender.key_writer")
    rig_mod = _ext(ext, "core.rig")
    scene_reader = _ext(ext, "blender.scene_reader")
    rig = scene_reader.read_rig(tgt)
    basis = rig_mod.pose_from_result(rig, rotations, cache.root_positions)[0]
    out = {}
    for b in cache.bones:
        name = cache.rig.bone_names[b]
        path, values = key_writer._rotation_channels(tgt.pose.bones[name].rotation_mode, basis[:, rig.bone_index(name)])
        for i in range(values.shape[1]):
            out[(f'pose.bones["{bpy.utils.escape_identifier(name)}"].{path}', i)] = values[:, i]
    return out


def _assert_keys(curves, expected, frames):
    for key, values in expected.items():
        f, v = curves[key]
        assert np.allclose(f, frames), key
        assert np.abs(v - values).max() < TOL, (key, np.abs(v - values).max())


def _curves(action, obj=None) -> dict:
    """{(data path, index): (frames, values)} of an action's F-curves (the object's slot)."""
    from bpy_extras import anim_utils

    slot = obj.animation_data.action_slot if obj is not None else action.slots[0]
    cb = anim_utils.action_get_channelbag_for_slot(action, slot)
    out = {}
    for fc in cb.fcurves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[(fc.data_path, fc.array_index)] = (co[0::2].copy(), co[1::2].copy())
    return out
