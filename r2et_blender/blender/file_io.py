"""Files in and out of a scene with Blender's own importers and exporters.

Inputs: .bvh, .fbx, .glb/.gltf, .blend (objects appended). Outputs: .blend, .fbx, .glb/.gltf, .bvh.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..core import bvh_check, input_checks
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


def check_input(path: str | Path, notes: list | None = None) -> None:
    """The checks :func:`import_file` makes before an importer runs (cheap; raises one line):
    an existing file (not a folder), a supported suffix, the format's signature, and for BVH the
    whole file (:func:`..core.bvh_check.check_bvh`: structure, frame count, Frame Time, finite
    values). Remarks that do not stop the import (a BVH Frames header that disagrees with its
    data) are appended to ``notes``."""
    path = Path(path)
    input_checks.check_source_path(path, "motion or character")
    suffix = path.suffix.lower()
    if suffix not in INPUT_SUFFIXES:
        raise FileFormatError(f"{path.name}: unsupported input format '{suffix}' (use {', '.join(INPUT_SUFFIXES)})")
    if suffix == ".bvh":
        info = bvh_check.check_bvh(path)
        if notes is not None:
            notes.extend(f"{path.name}: {n}" for n in info.notes)
    else:
        input_checks.check_signature(path)


@contextlib.contextmanager
def quiet_output(enabled: bool = True):
    """Silence what Blender's importers and exporters print (Python ``print`` and C-level
    output on file descriptors 1 and 2) while the block runs; ``enabled`` False: their output
    goes to stdout (never to stderr, which holds the command line's own lines)."""
    if not enabled:
        with contextlib.redirect_stderr(sys.stdout):
            yield
        return
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    yield
            finally:
                _flush_c_streams()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for fd in saved:
            os.close(fd)


def _flush_c_streams() -> None:
    """fflush(NULL): C-level output buffered by Blender lands in the sink, not after it."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except Exception:  # noqa: BLE001  (no libc symbol table, e.g. on Windows: nothing buffered to lose)
        pass


def import_file(path: str | Path, notes: list | None = None, *, checked: bool = False) -> list:
    """Import a file into the current scene and return the new objects (after
    :func:`check_input`, whose remarks go to ``notes``; ``checked``: the caller has just run
    it)."""
    path = Path(path)
    if not checked:
        check_input(path, notes)
    suffix = path.suffix.lower()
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


PICK_RULE = {"source": "the animated one with most bones", "target": "the one that deforms a mesh, most bones"}
"""How :func:`pick_armature` chooses among several armatures of a file (said in its note)."""


def _deforms(arm, meshes) -> bool:
    return any((m.type == "ARMATURE" and m.object == arm) for ob in meshes for m in ob.modifiers) or \
        any(ob.parent == arm and ob.parent_type == "ARMATURE" for ob in meshes)


def pick_armature(objects, *, role: str, path: str | Path = "", name: str | None = None,
                  notes: list | None = None) -> "bpy.types.Object":
    """The armature a file is about: ``name`` (an object name, ``--source-armature`` /
    ``--target-armature``) when given, else by :data:`PICK_RULE`: for a source the one with an
    action, for a target the one that deforms meshes; ties go to the one with most bones (then
    the first name). With several armatures, which one was taken is appended to ``notes``."""
    arms = sorted((ob for ob in objects if ob.type == "ARMATURE"), key=lambda ob: ob.name)
    where = f"{Path(path).name}: " if path else ""
    if not arms:
        raise FileFormatError(f"{where}no armature in the file")
    if name:
        chosen = next((ob for ob in arms if ob.name == name), None)
        if chosen is None:
            raise FileFormatError(f"{where}no armature named '{name}' (armatures: {', '.join(a.name for a in arms)})")
        if role == "source" and not _has_action(chosen):
            raise FileFormatError(f"{where}the armature '{name}' has no action")
        return chosen
    candidates = arms
    if role == "source":
        candidates = [ob for ob in arms if _has_action(ob)]
        if not candidates:
            raise FileFormatError(f"{where}no animated armature in the file")
    else:
        meshes = [ob for ob in objects if ob.type == "MESH"]
        candidates = [a for a in arms if _deforms(a, meshes)] or arms
    chosen = max(candidates, key=lambda ob: (len(ob.data.bones), [-ord(c) for c in ob.name]))
    if len(arms) > 1 and notes is not None:
        notes.append(f"{where}{len(arms)} armatures ({', '.join(a.name for a in arms)}): took '{chosen.name}' as "
                     f"{role} ({PICK_RULE[role]}; --{role}-armature NAME chooses)")
    return chosen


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
