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
            with bpy.data.libraries.load(str(path), link=False) as (src, dst):
                dst.objects = list(src.objects)
            _link_appended(dst.objects)
    except FileFormatError:
        raise
    except Exception as exc:  # importer errors arrive as RuntimeError with a long text
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise FileFormatError(f"{path.name}: cannot import ({first})") from None
    new = [ob for ob in bpy.data.objects if ob not in before]
    if suffix == ".bvh":
        for ob in new:
            if ob.type == "ARMATURE":
                _bvh_units(ob)
    return new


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
        _ok(bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True), "save", path)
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
        _select_only([target_obj])
        _ok(bpy.ops.export_anim.bvh(filepath=str(path), frame_start=int(frame_range[0]),
                                    frame_end=int(frame_range[1])), "export", path)
    return path
