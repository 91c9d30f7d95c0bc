"""Files in and out of a scene with Blender's own importers and exporters.

Inputs: .bvh, .fbx, .glb/.gltf, .blend (objects appended). Outputs: .blend, .fbx, .glb/.gltf, .bvh.
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.errors import FileFormatError

INPUT_SUFFIXES = (".bvh", ".fbx", ".glb", ".gltf", ".blend")
OUTPUT_SUFFIXES = (".blend", ".fbx", ".glb", ".gltf", ".bvh")
_CM_THRESHOLD = 10.0
"""A BVH skeleton taller than this (file units) is taken to be in centimetres."""


def _ok(result, what: str, path: Path) -> None:
    if "FINISHED" not in result:
        raise FileFormatError(f"{path.name}: Blender could not {what} it")


def _link_appended(objects) -> None:
    coll = bpy.context.scene.collection
    for ob in objects:
        if ob is not None and ob.name not in coll.objects:
            coll.objects.link(ob)


def _operator_message(exc: BaseException) -> str:
    """The useful line of an importer's error: ``bpy.ops`` raises RuntimeError("Error: Python:
    Traceback ... Exception: <message>\nLocation: .../ops.py:109") or ("Error: <message>")."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith("Location:")]
    if not lines:
        return type(exc).__name__
    msg = lines[-1]
    for prefix in ("Error:", "Python:", "Exception:"):
        if msg.startswith(prefix):
            msg = msg[len(prefix):].strip()
    return msg or type(exc).__name__


def _append_blend(path: Path) -> None:
    """Append every object of a .blend file (with their data, actions, ...) to the current scene,
    and take over the file's frame rate (as the BVH and FBX importers do): its actions are keyed in
    frames of that rate."""
    with bpy.data.libraries.load(str(path), link=False) as (src, dst):
        dst.objects = list(src.objects)
        # Appended in the same load, so the scene shares the appended objects (no duplicates).
        dst.scenes = list(src.scenes[:1])
    _link_appended(dst.objects)
    scene = bpy.context.scene
    for sc in dst.scenes:
        if sc is None or sc == scene:
            continue
        scene.render.fps, scene.render.fps_base = sc.render.fps, sc.render.fps_base
        collections = list(sc.collection.children_recursive)
        bpy.data.scenes.remove(sc)
        for coll in collections:
            if coll.users == 0:
                bpy.data.collections.remove(coll)


def import_file(path: str | Path) -> list:
    """Import a file into the current scene and return the new objects."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in INPUT_SUFFIXES:
        raise FileFormatError(f"{path.name}: unsupported input format '{suffix}' (use {', '.join(INPUT_SUFFIXES)})")
    before = set(bpy.data.objects)
    try:
        if suffix == ".bvh":
            _ok(bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True,
                                        update_scene_duration=True), "import", path)
        elif suffix == ".fbx":
            _ok(bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0), "import", path)
        elif suffix in (".glb", ".gltf"):
            _ok(bpy.ops.import_scene.gltf(filepath=str(path)), "import", path)
        else:
            _append_blend(path)
    except FileFormatError:
        raise
    except Exception as exc:  # importer errors arrive as RuntimeError with a long text
        raise FileFormatError(f"{path.name}: cannot import ({_operator_message(exc)})") from None
    new = [ob for ob in bpy.data.objects if ob not in before]
    if suffix == ".bvh":
        for ob in new:
            if ob.type == "ARMATURE":
                _bvh_units(ob)
    elif suffix == ".fbx":
        for ob in new:
            if ob.type == "ARMATURE":
                _disconnect_bones(ob)
    return new


def _disconnect_bones(ob) -> None:
    """The FBX importer connects every bone whose head sits on its parent's tail (a layout choice,
    not data of the file). A connected bone ignores its location channels, so a connected hips
    (Unreal's ``pelvis`` under ``root``) lost the root motion: disconnect the bones of our own fresh
    import (heads, tails, rolls and the pose are unchanged)."""
    if not any(b.use_connect for b in ob.data.bones):
        return
    view_layer = bpy.context.view_layer
    active = view_layer.objects.active
    selected = [o for o in view_layer.objects if o.select_get()]
    if active is not None and active.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    _select_only([ob])
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        for eb in ob.data.edit_bones:
            eb.use_connect = False
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        for o in view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = active


def _bvh_units(ob) -> None:
    """BVH has no unit: a skeleton over 10 units tall is in centimetres → object scale 0.01
    (the object is our own fresh import, not a user's)."""
    heads = np.array([list(b.head_local) for b in ob.data.bones])
    if len(heads) and np.ptp(heads, axis=0).max() > _CM_THRESHOLD:
        ob.scale = (0.01, 0.01, 0.01)
        ob.location = ob.location * 0.01
        bpy.context.view_layer.update()


def _has_action(ob) -> bool:
    return bool(ob.animation_data and ob.animation_data.action)


def pick_armature(objects, *, role: str, path: str | Path = "") -> "bpy.types.Object":
    """The armature a file is about: for a source the one with an action, for a target the one
    that deforms meshes; ties go to the one with most bones."""
    arms = [ob for ob in objects if ob.type == "ARMATURE"]
    where = f"{Path(path).name}: " if path else ""
    if not arms:
        raise FileFormatError(f"{where}no armature in the file")
    if role == "source":
        animated = [ob for ob in arms if _has_action(ob)]
        if not animated:
            raise FileFormatError(f"{where}no animated armature in the file")
        arms = animated
    else:
        meshes = [ob for ob in objects if ob.type == "MESH"]
        skinned = [a for a in arms if any(m.type == "ARMATURE" and m.object == a for ob in meshes for m in ob.modifiers)]
        arms = skinned or arms
    return max(arms, key=lambda ob: len(ob.data.bones))


def _select_only(objects) -> None:
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]


def export_file(path: str | Path, target_obj, meshes: list, frame_range: tuple[int, int]) -> Path:
    """Write the scene (.blend) or the target armature and its meshes (.fbx/.glb/.bvh)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise FileFormatError(f"{path.name}: unsupported output format '{suffix}' (use {', '.join(OUTPUT_SUFFIXES)})")
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = int(frame_range[0]), int(frame_range[1])
    if suffix == ".blend":
        prefs = bpy.context.preferences.filepaths
        versions = prefs.save_version
        prefs.save_version = 0  # no .blend1 backup next to an overwritten output
        try:
            _ok(bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True), "save", path)
        finally:
            prefs.save_version = versions
        return path
    _select_only([target_obj, *meshes])
    if suffix == ".fbx":
        _ok(bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, bake_anim=True,
                                     bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                                     add_leaf_bones=False), "export", path)
    elif suffix in (".glb", ".gltf"):
        _ok(bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True,
                                      export_format="GLB" if suffix == ".glb" else "GLTF_SEPARATE",
                                      export_animation_mode="ACTIVE_ACTIONS"), "export", path)
    else:
        _export_bvh(path, target_obj, frame_range)
    return path


_BVH_FROM_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Blender world (Z up, front -Y) → BVH (Y up, front +Z): the inverse of the BVH importer's
default ``axis_forward='-Z', axis_up='Y'``."""


def _export_bvh(path: Path, target_obj, frame_range: tuple[int, int]) -> None:
    """Blender's BVH exporter writes the armature's data space as it is and ignores the object
    transform, so a Z-up rig came out lying on its back. Export a temporary copy whose bone data is
    rotated into the Y-up BVH frame (object rotation included; units and root motion unchanged:
    the copy shares the action, and pose channels are relative to the rotated rest bones)."""
    from mathutils import Matrix

    rot = np.array(target_obj.matrix_world.to_3x3().normalized())
    conv = Matrix((_BVH_FROM_BLENDER @ rot).tolist()).to_4x4()
    tmp_data = target_obj.data.copy()
    tmp = target_obj.copy()
    tmp.data = tmp_data
    try:
        bpy.context.scene.collection.objects.link(tmp)
        tmp_data.transform(conv)
        tmp.matrix_world = target_obj.matrix_world @ conv.inverted()
        _select_only([tmp])
        _ok(bpy.ops.export_anim.bvh(filepath=str(path), frame_start=int(frame_range[0]),
                                    frame_end=int(frame_range[1])), "export", path)
    finally:
        bpy.data.objects.remove(tmp)
        bpy.data.armatures.remove(tmp_data)
        _select_only([target_obj])
