"""The built extension zip, installed into Blender and used as a user would.

The zip is installed once per session (``installed_extension`` in conftest.py): a Blender class can
be registered only once per process, and the dev package (``r2et_blender``) is never registered in
tests, so everything here goes through ``bl_ext.user_default.r2et_blender``.
"""
from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import rigs

from r2et_blender.paths import REPO_ROOT

CLIP = "dataset-1_bye_feminine_001.bvh"


def _operator_registered() -> bool:
    import bpy

    try:
        bpy.ops.r2et.retarget.get_rna_type()
    except KeyError:
        return False
    return True


def _action_signature(action):
    """Every F-curve of the action: (data path, index, keyframe co bytes)."""
    sig = []
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    sig.append((bag.slot.identifier, fc.data_path, fc.array_index, co.tobytes()))
    return sorted(sig)


@pytest.fixture
def user_scene(installed_extension, empty_scene, bandai_clip):
    """An empty scene with an imported Bandai BVH (source) and a skinned Mixamo test character
    (target) that already has an action of its own."""
    import bpy

    assert installed_extension.__name__ in bpy.context.preferences.addons  # read_homefile kept it
    bvh = bandai_clip(CLIP)
    assert bpy.ops.import_anim.bvh(filepath=str(bvh), update_scene_fps=True,
                                   update_scene_duration=True) == {"FINISHED"}
    source = bpy.context.view_layer.objects.active
    assert source is not None and source.type == "ARMATURE"
    source.scale = (0.01, 0.01, 0.01)  # the clip is in centimetres

    target, mesh = rigs.build_character("mixamo", "T", name="Hero", location=(1.5, 0.0, 0.0))
    pb = target.pose.bones["Hips"]
    pb.rotation_mode = "QUATERNION"
    for f, x in ((1, 0.0), (10, 0.2)):
        pb.rotation_quaternion = (1.0, x, 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    old_action = target.animation_data.action
    old_action.name = "HeroIdle"
    bpy.context.view_layer.update()
    source_keys = _action_signature(source.animation_data.action)
    assert len(source_keys) > 50
    return dict(source=source, target=target, mesh=mesh, source_action=source.animation_data.action,
                source_keys=source_keys, old_action=old_action)


def _check_retarget(s, *, method: str, previous: str):
    """After a successful retarget of ``s['source']`` onto ``s['target']``."""
    import bpy

    source, target = s["source"], s["target"]
    action = target.animation_data.action
    assert action is not None and action.name != previous
    assert s["source_action"].name in action.name and target.name in action.name, action.name
    assert action.name in bpy.data.actions
    assert len(action.slots) == 1 and target.animation_data.action_slot == action.slots[0]
    prev = bpy.data.actions[previous]
    assert prev.use_fake_user, f"previous action '{previous}' is not kept with a fake user"
    # The source is untouched: same action, same keys.
    assert source.animation_data.action == s["source_action"]
    assert _action_signature(s["source_action"]) == s["source_keys"]
    report = bpy.context.scene.r2et.last_report
    resolved = ("r2et", "copy") if method == "auto" else (method,)  # auto: R²ET once weights exist
    assert report.split(":")[0] in resolved and action.name in report and previous in report, report
    # The whole clip was written.
    frames = action.frame_range
    assert frames[1] - frames[0] > 100
    return action


# --- installation -------------------------------------------------------------------------------


def test_installed_and_enabled(installed_extension):
    import bpy

    name = installed_extension.__name__
    assert name == "bl_ext.user_default.r2et_blender"
    assert name in bpy.context.preferences.addons
    assert _operator_registered()
    assert hasattr(bpy.types.Scene, "r2et")
    assert hasattr(bpy.types, "R2ET_PT_retarget")
    assert bpy.types.R2ET_PT_retarget.__module__.startswith(name + ".")
    assert bpy.types.R2ET_OT_retarget.__module__.startswith(name + ".")


def test_loaded_from_installed_location(installed_extension):
    user_resources = Path(os.environ["BLENDER_USER_RESOURCES"]).resolve()
    name = installed_extension.__name__
    submodules = {k: m for k, m in sys.modules.items() if k == name or k.startswith(name + ".")}
    assert f"{name}.blender.operators.retarget" in submodules
    for key, module in submodules.items():
        path = Path(module.__file__).resolve()
        assert path.is_relative_to(user_resources), f"{key} is loaded from {path}"
        assert not path.is_relative_to(REPO_ROOT), f"{key} is loaded from the repository: {path}"
    # The dev package's Blender layer was not registered behind the extension's back.
    dev = sys.modules.get("r2et_blender.blender.registration")
    assert dev is None or dev._cli_handle is None


# --- the user's path ------------------------------------------------------------------------------


def test_retarget_from_panel_choice(user_scene):
    import bpy

    s = user_scene
    settings = bpy.context.scene.r2et
    settings.source, settings.target, settings.method = s["source"], s["target"], "copy"
    n_actions = len(bpy.data.actions)
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert len(bpy.data.actions) == n_actions + 1
    _check_retarget(s, method="copy", previous="HeroIdle")
    assert s["old_action"].name == "HeroIdle" and s["old_action"].users >= 1


def test_retarget_with_arguments(user_scene):
    import bpy

    s = user_scene
    assert bpy.context.scene.r2et.source is None
    result = bpy.ops.r2et.retarget(source=s["source"].name, target=s["target"].name,
                                   method="copy_raw_root")
    assert result == {"FINISHED"}
    first = _check_retarget(s, method="copy_raw_root", previous="HeroIdle")
    # Again, with the panel's default method: the first result is kept in turn.
    assert bpy.ops.r2et.retarget(source=s["source"].name, target=s["target"].name) == {"FINISHED"}
    auto = "r2et" if any((REPO_ROOT / "models" / n).is_file() for n in ("r2et_cpu.pt", "r2et_cpu.npz")) else "copy"
    second = _check_retarget(s, method=auto, previous=first.name)
    assert second != first and "HeroIdle" in bpy.data.actions


def test_retarget_from_selection(user_scene):
    import bpy

    s = user_scene
    settings = bpy.context.scene.r2et
    assert settings.source is None and settings.target is None
    view_layer = bpy.context.view_layer
    for ob in view_layer.objects:
        ob.select_set(False)
    s["source"].select_set(True)
    s["target"].select_set(True)
    s["mesh"].select_set(True)  # a selected mesh does not confuse the choice
    view_layer.objects.active = s["target"]
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    _check_retarget(s, method=settings.method, previous="HeroIdle")


def test_result_survives_save_and_reopen(user_scene, tmp_path):
    import bpy

    s = user_scene
    settings = bpy.context.scene.r2et
    settings.source, settings.target, settings.method = s["source"], s["target"], "copy_raw_root"
    settings.copy_extras = False
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    action = _check_retarget(s, method="copy_raw_root", previous="HeroIdle")
    names = dict(source=s["source"].name, target=s["target"].name, action=action.name,
                 report=settings.last_report, source_action=s["source_action"].name)
    path = tmp_path / "retargeted.blend"
    assert bpy.ops.wm.save_as_mainfile(filepath=str(path)) == {"FINISHED"}

    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.wm.open_mainfile(filepath=str(path)) == {"FINISHED"}
    settings = bpy.context.scene.r2et
    target = bpy.data.objects[names["target"]]
    assert target.animation_data.action.name == names["action"]
    assert target.animation_data.action_slot is not None
    assert bpy.data.objects[names["source"]].animation_data.action.name == names["source_action"]
    assert bpy.data.actions["HeroIdle"].use_fake_user
    assert settings.source.name == names["source"] and settings.target.name == names["target"]
    assert settings.method == "copy_raw_root" and settings.copy_extras is False
    assert settings.last_report == names["report"]


class _Layout:
    """Stand-in for a panel's UILayout that records what is drawn."""

    def __init__(self, log=None):
        self.log = [] if log is None else log
        self.enabled, self.scale_y = True, 1.0

    def _sub(self, *_a, **_k):
        return _Layout(self.log)

    column = row = box = _sub

    def prop(self, data, name, **_k):
        self.log.append(("prop", name, self.enabled))

    def operator(self, idname, **_k):
        self.log.append(("operator", idname, self.enabled))

    def label(self, text="", **_k):
        self.log.append(("label", text, self.enabled))


def _draw_panel():
    import types

    import bpy

    layout = _Layout()
    bpy.types.R2ET_PT_retarget.draw(types.SimpleNamespace(layout=layout), bpy.context)
    return layout.log


def test_panel_draws_and_enables_the_button(user_scene):
    import bpy

    s = user_scene
    view_layer = bpy.context.view_layer
    for ob in view_layer.objects:
        ob.select_set(False)
    view_layer.objects.active = None
    log = _draw_panel()
    assert [e[1] for e in log if e[0] == "prop"] == ["source", "target", "method", "copy_extras", "show_readout"]
    assert ("operator", "r2et.retarget", False) in log  # nothing to retarget yet
    # The selection fallback enables the button too (source selected, target active).
    s["source"].select_set(True)
    s["target"].select_set(True)
    view_layer.objects.active = s["target"]
    assert ("operator", "r2et.retarget", True) in _draw_panel()
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    report = bpy.context.scene.r2et.last_report
    labels = [e[1] for e in _draw_panel() if e[0] == "label"]
    assert labels and "; ".join(labels) == report


# --- the command line of the installed package ------------------------------------------------------


def test_installed_cli_command(installed_extension, empty_scene, bandai_clip, tmp_path):
    import bpy

    cli = importlib.import_module(installed_extension.__name__ + ".blender.cli_command")
    assert Path(cli.__file__).resolve().is_relative_to(Path(os.environ["BLENDER_USER_RESOURCES"]).resolve())
    rigs.build_character("ue", "A", name="Ranger", height=1.9)
    glb = tmp_path / "ranger.glb"
    assert bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB") == {"FINISHED"}
    out = tmp_path / "out" / "bye_ranger.blend"
    out.parent.mkdir()
    bvh = bandai_clip(CLIP)
    code = cli.execute(["retarget", "--source", str(bvh), "--target", str(glb), "--out", str(out), "-q"])
    assert code == 0
    assert out.is_file()
    with bpy.data.libraries.load(str(out)) as (data_from, _data_to):
        actions = list(data_from.actions)
    assert any("→" in a for a in actions), actions
    # A bad input is one error and exit code 1, not an exception.
    assert cli.execute(["retarget", "-s", str(tmp_path / "missing.bvh"), "-t", str(glb),
                        "-o", str(tmp_path / "x.blend"), "-q"]) == 1
    assert cli.execute(["--help"]) == 0


# --- disable and enable -------------------------------------------------------------------------


def test_disable_and_enable_again(installed_extension):
    import bpy

    name = installed_extension.__name__
    try:
        assert bpy.ops.preferences.addon_disable(module=name) == {"FINISHED"}
        assert name not in bpy.context.preferences.addons
        assert not _operator_registered()
        with pytest.raises(AttributeError):
            bpy.ops.r2et.retarget()
        assert not hasattr(bpy.types, "R2ET_PT_retarget")
        assert not hasattr(bpy.types.Scene, "r2et")
    finally:
        if name not in bpy.context.preferences.addons:
            assert bpy.ops.preferences.addon_enable(module=name) == {"FINISHED"}
    assert name in bpy.context.preferences.addons
    assert _operator_registered()
    assert hasattr(bpy.types, "R2ET_PT_retarget") and hasattr(bpy.types.Scene, "r2et")
    bpy.ops.wm.read_homefile(use_empty=True)
    with pytest.raises(RuntimeError, match="Choose a source and a target"):
        bpy.ops.r2et.retarget()
