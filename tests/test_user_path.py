"""The whole user path (issue #6), headless, through the INSTALLED extension zip: import two bundled
characters, animate one, pick source and target in the panel, press Retarget (one undo step), move
a balance slider, press a balance button, undo them one by one and redo, save the .blend and open
it again with the balance settings and the cached R²ET intermediates intact, and re-blend there.

No trained weights ship: a randomly initialised cpu-preset R²ET (moved off its initialisation so
the shape module acts), exported for the numpy backend, is chosen through the add-on preferences'
model file, as a user would choose a downloaded model.

Undo: the UI pushes an undo step after every edit of a property through a button and after every
operator with ``UNDO`` in its options. Headless there are no buttons, so the slider edit is
followed by ``bpy.ops.ed.undo_push`` (what the UI does), and the operators run as the UI calls
them, ``("EXEC_DEFAULT", True)`` (undo on). ``bpy.ops.ed.undo`` / ``redo`` then walk Blender's
real (memfile) undo stack. After an undo every Python reference to an ID is stale; objects and
actions are looked up by name again.
"""
from __future__ import annotations

import importlib
import re
import time

import numpy as np
import pytest
from balance_checks import TOL, _assert_keys, _curves, _expected_keys, _ext  # noqa: F401

from r2et_blender.paths import REPO_ROOT

CHARACTERS = REPO_ROOT / "assets" / "characters"
FRAMES = (1, 8, 16, 24, 32)
MOVED = ("LeftArm", "RightArm", "LeftForeArm", "RightForeArm")


@pytest.fixture(scope="module")
def model_file(random_r2et_npz):
    return random_r2et_npz


def _same(a: dict, b: dict, tol: float = 0.0) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[k][0], b[k][0]) and np.abs(a[k][1] - b[k][1]).max(initial=0.0) <= tol for k in a)


def _bone_keys(curves: dict, bone: str) -> dict:
    return {k: v for k, v in curves.items() if k[0].startswith(f'pose.bones["{bone}"].rotation')}


def _moved(a: dict, b: dict, bone: str) -> float:
    """Largest change of ``bone``'s rotation keys between two snapshots."""
    ka, kb = _bone_keys(a, bone), _bone_keys(b, bone)
    assert ka and ka.keys() == kb.keys(), bone
    return max(np.abs(ka[k][1] - kb[k][1]).max() for k in ka)


def _import(ext, name: str):
    file_io = _ext(ext, "blender.file_io")
    return file_io.pick_armature(file_io.import_file(CHARACTERS / f"{name}.glb"), role="target")


def _animate(arm) -> None:
    """A short user action: arms swinging in front of the body and folding (keyframes)."""
    import bpy

    for i, f in enumerate(FRAMES):
        a = 0.65 * i  # the last frames take the forearms into the obese body under Copy
        for bone, sign in (("LeftArm", 1.0), ("RightArm", -1.0)):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = (np.cos(a / 2), np.sin(a / 2) * 0.6, 0.0, sign * np.sin(a / 2) * 0.8)
            pb.keyframe_insert("rotation_quaternion", frame=f)
        for bone in ("LeftForeArm", "RightForeArm"):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = (np.cos(a / 3), 0.0, np.sin(a / 3), 0.0)
            pb.keyframe_insert("rotation_quaternion", frame=f)
    for bone in MOVED:
        arm.pose.bones[bone].rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    arm.animation_data.action.name = "Fold"
    bpy.context.view_layer.update()


def _push(message: str) -> None:
    import bpy

    assert bpy.ops.ed.undo_push(message=message) == {"FINISHED"}


def test_user_path(installed_extension, empty_scene, model_file, tmp_path):
    import bpy

    t_start = time.perf_counter()
    ext = installed_extension
    balance = _ext(ext, "blender.balance")
    blend = _ext(ext, "core.blend")
    prefs = bpy.context.preferences.addons[ext.__name__].preferences
    prefs.model_file = str(model_file)  # Preferences → Add-ons → R²ET → Model File
    assert prefs.status == "", prefs.status
    try:
        # --- the scene: a performer with an action, a target with an action of its own -----------
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 30, 1.0
        src = _import(ext, "thin_woman")
        tgt = _import(ext, "obese_man")
        src.name, tgt.name = "Performer", "Hero"
        src.location.x, tgt.location.x = -0.6, 0.6
        _animate(src)
        pb = tgt.pose.bones["Hips"]
        pb.rotation_mode = "QUATERNION"
        pb.keyframe_insert("rotation_quaternion", frame=1)
        tgt.animation_data.action.name = "HeroIdle"
        bpy.context.view_layer.update()
        source_keys = _curves(bpy.data.actions["Fold"])
        idle_keys = _curves(bpy.data.actions["HeroIdle"])

        # --- pick source and target in the panel, press Retarget ---------------------------------
        settings = scene.r2et
        settings.source, settings.target = src, tgt
        assert settings.method == "auto"
        _push("before retarget")
        assert bpy.ops.r2et.retarget("EXEC_DEFAULT", True) == {"FINISHED"}
        assert settings.last_report.startswith("r2et:"), settings.last_report
        result = tgt.animation_data.action
        result_name = result.name
        assert result_name == "Fold → Hero" and result_name in settings.last_report
        assert result[balance.METHOD_KEY] == "r2et" and balance.CACHE_KEY in result
        assert bpy.data.actions["HeroIdle"].use_fake_user and _same(_curves(bpy.data.actions["HeroIdle"]), idle_keys)
        assert src.animation_data.action.name == "Fold" and _same(_curves(bpy.data.actions["Fold"]), source_keys)
        cache = balance.load_cache(result)
        assert cache.num_frames == FRAMES[-1] and np.allclose(cache.frames, 1 + np.arange(FRAMES[-1]))
        run_keys = _curves(result)
        _assert_keys(run_keys, _expected_keys(ext, tgt, cache, blend.reblend(cache.info)), cache.frames)
        strength = tgt.r2et_balance.strength
        assert strength == pytest.approx(0.8)

        # --- a slider: RightArm's gain (the UI pushes an undo step after the edit); the right
        # forearm enters the obese body, so the run corrected that arm (the push-out) -----------
        assert settings.last_report.count("push-out took the arms out of the body:") == 1
        assert re.search(r"push-out took the arms out of the body: (left arm on \d+ of \d+ frames, )?right arm on",
                         settings.last_report), settings.last_report
        tgt.r2et_balance.RightArm.gain = 0.3
        _push("Gain")
        assert tgt.r2et_balance.status == ""
        slider_keys = _curves(result)
        expected = _expected_keys(ext, tgt, cache, blend.reblend(cache.info, strength, {"RightArm": 0.3}))
        _assert_keys(slider_keys, expected, cache.frames)
        assert _moved(slider_keys, run_keys, "RightArm") > 1e-3
        assert _moved(slider_keys, run_keys, "LeftArm") < TOL  # rewritten (a limb bone), not moved
        for bone in ("Hips", "Spine1", "Head", "LeftHand"):  # bones outside the limbs: not rewritten
            assert _bone_keys(run_keys, bone) and _same(_bone_keys(slider_keys, bone), _bone_keys(run_keys, bone)), bone

        # --- a button: Semantics Only ------------------------------------------------------------
        assert bpy.ops.r2et.balance("EXEC_DEFAULT", True, preset="semantics") == {"FINISHED"}  # the panel's target
        semantic_keys = _curves(result)
        _assert_keys(semantic_keys, _expected_keys(ext, tgt, cache, cache.q_sem), cache.frames)
        assert tgt.r2et_balance.LeftArm.mode == "fixed" and tgt.r2et_balance.LeftArm.weight == 0.0
        assert _moved(semantic_keys, slider_keys, "RightArm") > 1e-3

        # --- undo, step by step ------------------------------------------------------------------
        assert bpy.ops.ed.undo() == {"FINISHED"}  # the button
        tgt = bpy.data.objects["Hero"]
        joint = tgt.r2et_balance.RightArm
        assert (joint.mode, joint.gain) == ("learned", pytest.approx(0.3))
        assert _same(_curves(tgt.animation_data.action), slider_keys)
        assert bpy.ops.ed.undo() == {"FINISHED"}  # the slider
        tgt = bpy.data.objects["Hero"]
        assert tgt.r2et_balance.RightArm.gain == pytest.approx(1.0)
        assert tgt.animation_data.action.name == result_name and _same(_curves(tgt.animation_data.action), run_keys)
        assert bpy.ops.ed.undo() == {"FINISHED"}  # the retarget
        tgt = bpy.data.objects["Hero"]
        assert tgt.animation_data.action.name == "HeroIdle" and result_name not in bpy.data.actions
        assert _same(_curves(bpy.data.actions["Fold"]), source_keys)
        # ... and redo the retarget: the result and its cache come back, and re-blend.
        assert bpy.ops.ed.redo() == {"FINISHED"}
        tgt = bpy.data.objects["Hero"]
        result = tgt.animation_data.action
        assert result.name == result_name and _same(_curves(result), run_keys)
        again = balance.load_cache(result)
        for name in ("q_sem", "q_shape", "w", "root_positions", "frames"):
            assert np.array_equal(getattr(again, name), getattr(cache, name)), name
        tgt.r2et_balance.RightArm.mode = "fixed"
        tgt.r2et_balance.RightArm.weight = 1.0
        assert tgt.r2et_balance.status == ""
        fixed_keys = _curves(result)
        assert _moved(fixed_keys, run_keys, "RightArm") > 1e-3 and _moved(fixed_keys, run_keys, "LeftArm") < TOL
        _push("Weight")

        # --- save, open again: settings, cache and keys intact, re-blending works ----------------
        path = tmp_path / "hero.blend"
        assert bpy.ops.wm.save_as_mainfile(filepath=str(path)) == {"FINISHED"}
        bpy.ops.wm.read_homefile(use_empty=True)
        assert "Hero" not in bpy.data.objects
        assert bpy.ops.wm.open_mainfile(filepath=str(path)) == {"FINISHED"}
        scene = bpy.context.scene
        tgt = bpy.data.objects["Hero"]
        assert scene.r2et.source.name == "Performer" and scene.r2et.target == tgt
        joint = tgt.r2et_balance.RightArm
        assert (joint.mode, joint.weight) == ("fixed", pytest.approx(1.0))
        assert tgt.r2et_balance.LeftArm.mode == "learned" and tgt.r2et_balance.strength == pytest.approx(strength)
        result = tgt.animation_data.action
        assert result.name == result_name and _same(_curves(result), fixed_keys)
        reopened = balance.load_cache(result)
        for name in ("q_sem", "q_shape", "w", "root_positions", "frames"):
            assert np.array_equal(getattr(reopened, name), getattr(cache, name)), name
        assert reopened.rig.bone_names == cache.rig.bone_names and reopened.bones == cache.bones
        assert np.array_equal(reopened.rig.alignment, cache.rig.alignment)
        assert _same(_curves(bpy.data.actions["Fold"]), source_keys)
        assert bpy.data.actions["HeroIdle"].use_fake_user
        tgt.r2et_balance.LeftArm.gain = 0.5
        assert tgt.r2et_balance.status == ""
        expected = _expected_keys(ext, tgt, reopened, blend.reblend(
            reopened.info, strength, {"LeftArm": 0.5, "RightArm": 1.0}, {"RightArm": "fixed"}))
        _assert_keys(_curves(result), expected, reopened.frames)
        assert bpy.ops.r2et.balance("EXEC_DEFAULT", True, preset="learned") == {"FINISHED"}
        assert _same(_curves(result), run_keys, TOL)  # the run's own keys again
        assert time.perf_counter() - t_start < 30
    finally:
        bpy.context.preferences.addons[ext.__name__].preferences.model_file = ""
