"""Mapping review and add-on preferences of the installed extension.

- ``r2et.mapping_detect`` / ``mapping_save`` / ``mapping_load`` and the editable list stored on the
  armature object (``Object.r2et_mapping``), used by ``r2et.retarget`` when the armature's
  ``r2et_mapping_override`` is on;
- the add-on preferences (backend, threads, model file).
"""
from __future__ import annotations

import importlib
import json
import os
import sys
import types
from pathlib import Path

import pytest

import rigs


@pytest.fixture
def scene(installed_extension, empty_scene):
    return empty_scene


def _module(ext, name):
    return importlib.import_module(f"{ext.__name__}.{name}")


def _source():
    import bpy

    src, _ = rigs.build_character("mixamo", "T", name="Src", with_mesh=False, location=(-1.5, 0, 0))
    for name in ("Hips", "LeftHand", "LeftForeArm", "LeftToeBase"):
        pb = src.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        for i, f in enumerate((1, 9)):
            pb.rotation_quaternion = (1.0, 0.2 * i, 0.1 * i, 0.0)
            pb.keyframe_insert("rotation_quaternion", frame=f)
        pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    return src


def _choose(src, tgt):
    import bpy

    settings = bpy.context.scene.r2et
    settings.source, settings.target = src, tgt
    settings.method = "copy"
    settings.copy_extras = False


def _entries(obj) -> dict[str, str]:
    return {item.joint: item.bone for item in obj.r2et_mapping}


def _set_bone(obj, joint, bone):
    item = next(it for it in obj.r2et_mapping if it.joint == joint)
    item.bone = bone


def _local_pose(obj, bones, frame=9):
    """Local (matrix_basis) rotations of ``bones`` at ``frame``, rounded."""
    import bpy

    bpy.context.scene.frame_set(frame)
    return {b: tuple(round(v, 4) for v in obj.pose.bones[b].matrix_basis.to_quaternion()) for b in bones}


def _snapshot():
    import bpy

    ad = {ob.name: (ob.animation_data.action.name if ob.animation_data and ob.animation_data.action else None)
          for ob in bpy.data.objects}
    return ad, sorted(a.name for a in bpy.data.actions), bpy.context.scene.r2et.last_report


# --- detect ---------------------------------------------------------------------------------------


def test_detect_fills_the_list(scene, installed_extension):
    import bpy

    mapping = _module(installed_extension, "core.mapping")
    reader = _module(installed_extension, "blender.scene_reader")
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    bpy.context.scene.r2et.target = tgt
    assert not tgt.r2et_mapping_override and len(tgt.r2et_mapping) == 0
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    entries = _entries(tgt)
    assert 0 < len(entries) <= 22
    expected = mapping.detect_mapping(reader.bone_list(tgt)).joints
    assert {j: b for j, b in entries.items() if b} == expected
    assert tgt.r2et_mapping_override
    # By name, for scripts; an unknown name is one error.
    tgt.r2et_mapping.clear()
    assert bpy.ops.r2et.mapping_detect(armature="Tgt") == {"FINISHED"}
    assert {j: b for j, b in _entries(tgt).items() if b} == expected
    with pytest.raises(RuntimeError, match="No object named 'Nope'"):
        bpy.ops.r2et.mapping_detect(armature="Nope")


def test_detect_without_a_chosen_armature(scene):
    import bpy

    with pytest.raises(RuntimeError, match="Choose a source armature"):
        bpy.ops.r2et.mapping_detect(role="SOURCE")


# --- retarget with the edited mapping -------------------------------------------------------------


def test_retarget_uses_the_edited_mapping(scene):
    import bpy

    bones = ("LeftHand", "LeftHandIndex1")
    src = _source()
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    _choose(src, tgt)
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    auto = _local_pose(tgt, bones)

    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    _set_bone(tgt, "LeftHand", "LeftHandIndex1")  # a valid, different bone below the forearm
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    edited = _local_pose(tgt, bones)
    assert edited["LeftHand"] != auto["LeftHand"]
    assert edited["LeftHandIndex1"] != auto["LeftHandIndex1"]

    # Override off: back to the automatic detection (the list is kept).
    tgt.r2et_mapping_override = False
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert _local_pose(tgt, bones) == auto
    assert _entries(tgt)["LeftHand"] == "LeftHandIndex1"


def test_retarget_with_an_optional_joint_removed(scene):
    import bpy

    src = _source()
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    _choose(src, tgt)
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    auto = _local_pose(tgt, ["LeftToeBase"])
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    _set_bone(tgt, "LeftToeBase", "")
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert _local_pose(tgt, ["LeftToeBase"]) != auto


def test_edited_source_mapping_is_used(scene):
    import bpy

    src = _source()
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    _choose(src, tgt)
    assert bpy.ops.r2et.mapping_detect(role="SOURCE") == {"FINISHED"}
    _set_bone(src, "LeftHand", "NoSuchBone")
    with pytest.raises(RuntimeError, match="Edited bone mapping of 'Src'"):
        bpy.ops.r2et.retarget()


@pytest.mark.parametrize("joint, bone, expect", [
    ("LeftHand", "NoSuchBone", "'NoSuchBone', which is not a bone of this rig"),
    ("LeftArm", "RightArm", "RightArm"),  # used twice
    ("Hips", "", "Hips"),  # a required joint left empty
])
def test_invalid_edited_mapping_cancels(scene, installed_extension, joint, bone, expect):
    import bpy

    src = _source()
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    _choose(src, tgt)
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    _set_bone(tgt, joint, bone)
    before = _snapshot()
    with pytest.raises(RuntimeError) as exc_info:
        bpy.ops.r2et.retarget()
    text = str(exc_info.value).strip()
    assert text.startswith("Error: Edited bone mapping of 'Tgt': "), text
    assert "\n" not in text and "Traceback" not in text
    assert expect in text
    assert _snapshot() == before

    # The operator's own return value and report type.
    op = _module(installed_extension, "blender.operators.retarget").R2ET_OT_retarget
    reports = []
    fake = types.SimpleNamespace(source="", target="", method="",
                                 report=lambda kind, msg: reports.append((set(kind), msg)))
    assert op.execute(fake, bpy.context) == {"CANCELLED"}
    assert len(reports) == 1 and reports[0][0] == {"ERROR"} and reports[0][1] == text[len("Error: "):]
    assert _snapshot() == before


def test_empty_list_with_override_on_is_an_error(scene):
    import bpy

    src = _source()
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    _choose(src, tgt)
    tgt.r2et_mapping_override = True
    with pytest.raises(RuntimeError, match="list is empty"):
        bpy.ops.r2et.retarget()


# --- save / load ----------------------------------------------------------------------------------


def test_save_load_round_trip(scene, tmp_path, installed_extension):
    import bpy

    mapping = _module(installed_extension, "core.mapping")
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
    bpy.context.scene.r2et.target = tgt
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    _set_bone(tgt, "LeftHand", "LeftHandIndex1")
    _set_bone(tgt, "RightToeBase", "")
    saved = _entries(tgt)
    path = tmp_path / "presets" / "hero.json"
    assert bpy.ops.r2et.mapping_save(role="TARGET", filepath=str(path)) == {"FINISHED"}
    data = json.loads(path.read_text())
    assert data["joints"]["LeftHand"] == "LeftHandIndex1" and "RightToeBase" not in data["joints"]
    assert mapping.BoneMapping.load(path).joints == {j: b for j, b in saved.items() if b}

    # Onto another armature with the same bones.
    other, _ = rigs.build_character("mixamo", "T", name="Other", with_mesh=False, location=(2, 0, 0))
    assert bpy.ops.r2et.mapping_load(armature="Other", filepath=str(path)) == {"FINISHED"}
    assert _entries(other) == saved and other.r2et_mapping_override

    # A name without .json gets it.
    assert bpy.ops.r2et.mapping_save(armature="Other", filepath=str(tmp_path / "plain")) == {"FINISHED"}
    assert (tmp_path / "plain.json").is_file()


def test_load_errors(scene, tmp_path):
    import bpy

    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", with_mesh=False)
    bpy.context.scene.r2et.target = tgt
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(RuntimeError, match="not valid JSON"):
        bpy.ops.r2et.mapping_load(role="TARGET", filepath=str(bad))
    with pytest.raises(RuntimeError, match="Cannot read bone mapping file"):
        bpy.ops.r2et.mapping_load(role="TARGET", filepath=str(tmp_path / "missing.json"))
    assert len(tgt.r2et_mapping) == 0 and not tgt.r2et_mapping_override
    with pytest.raises(RuntimeError, match="no bone mapping to save"):
        bpy.ops.r2et.mapping_save(role="TARGET", filepath=str(tmp_path / "x.json"))


def test_default_presets_folder(installed_extension):
    edit = _module(installed_extension, "blender.mapping_edit")
    folder = edit.presets_dir()
    assert folder.is_dir() and folder.name == "mappings"
    assert folder.resolve().is_relative_to(Path(os.environ["BLENDER_USER_RESOURCES"]).resolve())


def test_mapping_saved_in_the_blend(scene, tmp_path):
    import bpy

    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", with_mesh=False)
    bpy.context.scene.r2et.target = tgt
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    _set_bone(tgt, "LeftHand", "LeftHandIndex1")
    path = tmp_path / "m.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    tgt = bpy.data.objects["Tgt"]
    assert tgt.r2et_mapping_override and _entries(tgt)["LeftHand"] == "LeftHandIndex1"


# --- the panel ------------------------------------------------------------------------------------


class _Layout:
    def __init__(self, log=None):
        self.log = [] if log is None else log
        self.enabled = True

    def _child(self, *_a, **_k):
        return _Layout(self.log)

    row = column = box = split = _child

    def prop(self, data, name, **_k):
        self.log.append(("prop", name))

    def label(self, text="", **_k):
        self.log.append(("label", text))

    def template_list(self, cls, list_id, *_a, **_k):
        self.log.append(("list", cls, list_id))

    def operator(self, idname, **_k):
        self.log.append(("operator", idname))
        return types.SimpleNamespace()


def test_mapping_panel_draws(scene):
    import bpy

    assert bpy.types.R2ET_PT_mapping.bl_parent_id == "R2ET_PT_retarget"
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", with_mesh=False)
    bpy.context.scene.r2et.target = tgt
    layout = _Layout()
    bpy.types.R2ET_PT_mapping.draw(types.SimpleNamespace(layout=layout), bpy.context)
    assert ("list", "R2ET_UL_mapping", "target") not in layout.log  # nothing detected yet
    assert ("operator", "r2et.mapping_detect") in layout.log
    assert bpy.ops.r2et.mapping_detect(role="TARGET") == {"FINISHED"}
    layout = _Layout()
    bpy.types.R2ET_PT_mapping.draw(types.SimpleNamespace(layout=layout), bpy.context)
    assert ("list", "R2ET_UL_mapping", "target") in layout.log
    assert {("operator", f"r2et.mapping_{n}") for n in ("detect", "save", "load")} <= set(layout.log)
    assert ("prop", "r2et_mapping_override") in layout.log


# --- preferences ----------------------------------------------------------------------------------


def _prefs(ext):
    import bpy

    return bpy.context.preferences.addons[ext.__name__].preferences


def test_preferences_backend(scene, installed_extension):
    import bpy

    prefs = _prefs(installed_extension)
    assert type(prefs).bl_idname == installed_extension.__name__
    try:
        for backend in ("numpy", "auto", "torch", "auto"):
            prefs.backend = backend
            assert prefs.status == "", (backend, prefs.status)
        # A retarget still works after the switches.
        src = _source()
        tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
        _choose(src, tgt)
        assert bpy.ops.r2et.retarget() == {"FINISHED"}
    finally:
        prefs.backend = "auto"


def test_preferences_threads(installed_extension):
    prefs = _prefs(installed_extension)
    assert prefs.threads == 1
    rna = type(prefs).bl_rna.properties["threads"]
    assert (rna.hard_min, rna.hard_max) == (1, 16)
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        prefs.threads = 2
        assert prefs.status == ""
        if torch is not None:
            assert torch.get_num_threads() == 2
    finally:
        prefs.threads = 1
        if torch is not None:
            torch.set_num_threads(before)


def test_preferences_model_file_errors(scene, installed_extension, tmp_path):
    import bpy

    prefs = _prefs(installed_extension)
    try:
        prefs.model_file = str(tmp_path / "missing.npz")
        assert "does not exist" in prefs.status
        src = _source()
        tgt, _ = rigs.build_character("mixamo", "T", name="Tgt")
        _choose(src, tgt)
        before = _snapshot()
        with pytest.raises(RuntimeError, match="does not exist"):
            bpy.ops.r2et.retarget()
        assert _snapshot() == before
        odd = tmp_path / "weights.bin"
        odd.write_bytes(b"")
        prefs.model_file = str(odd)
        assert "is no R²ET weights file" in prefs.status  # the core's one weights check (core.methods)
    finally:
        prefs.model_file = ""
    assert prefs.status == ""
    assert bpy.ops.r2et.retarget() == {"FINISHED"}


def test_preferences_after_disable_and_enable(installed_extension):
    import bpy

    name = installed_extension.__name__
    _prefs(installed_extension).backend = "numpy"
    try:
        assert bpy.ops.preferences.addon_disable(module=name) == {"FINISHED"}
        assert not hasattr(bpy.types.Object, "r2et_mapping")
        assert not hasattr(bpy.types, "R2ET_PT_mapping")
    finally:
        if name not in bpy.context.preferences.addons:
            assert bpy.ops.preferences.addon_enable(module=name) == {"FINISHED"}
    prefs = _prefs(installed_extension)
    assert prefs.backend in ("auto", "numpy") and prefs.threads >= 1
    prefs.backend = "auto"
    assert prefs.status == ""
    assert hasattr(bpy.types.Object, "r2et_mapping") and hasattr(bpy.types, "R2ET_PT_mapping")
