"""The balance sliders (issue #6, paper Fig. 8) of the installed add-on: the cache an R²ET run
leaves on its action, slider / button re-blends that rewrite only the moved bones' rotation keys,
animated settings evaluated per frame, save and reopen, Copy results, and what is never touched.

No trained weights ship: a small randomly initialised R²ET (exported for the numpy backend) is
chosen through the add-on preferences' model file."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

import rigs
from balance_checks import TOL, _assert_keys, _curves, _expected_keys, _ext  # noqa: F401



@pytest.fixture(scope="module")
def model_file(random_r2et_npz):
    return random_r2et_npz


@pytest.fixture
def scene(installed_extension, empty_scene, model_file):
    import bpy

    prefs = bpy.context.preferences.addons[installed_extension.__name__].preferences
    prefs.model_file = str(model_file)
    assert prefs.status == "", prefs.status
    # The sliders' mechanics need a shape correction on every frame: the do-no-harm checks
    # (core/residual_checks.py) would keep these synthetic poses, which never reach the body, at
    # q^γ, where a slider has nothing to blend. So this module's "r2et" runs without them.
    methods = _ext(installed_extension, "core.methods")
    checked = methods._REGISTRY["r2et"]

    def unchecked():
        m = checked()
        m.checks = False
        return m

    methods._REGISTRY["r2et"] = unchecked
    yield empty_scene
    prefs.model_file = ""


def _animate(arm, name="Hug", amount=0.35, frames=(1, 9, 17)):
    import bpy

    for i, f in enumerate(frames):
        for bone, sign in (("LeftArm", 1.0), ("RightArm", -1.0), ("LeftUpLeg", 0.5)):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            a = amount * i
            pb.rotation_quaternion = (np.cos(a / 2), 0.0, 0.0, sign * np.sin(a / 2))
            pb.keyframe_insert("rotation_quaternion", frame=f)
    for bone in ("LeftArm", "RightArm", "LeftUpLeg"):
        arm.pose.bones[bone].rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    arm.animation_data.action.name = name
    bpy.context.view_layer.update()
    return arm.animation_data.action


def _pair():
    src, _ = rigs.build_character("mixamo", "T", name="Src", location=(-1.5, 0, 0), resolution=0.6)
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", height=1.6, width_scale=1.4, resolution=0.6)
    _animate(src)
    return src, tgt


def _run(ext, src, tgt, method="r2et"):
    pipeline = _ext(ext, "blender.pipeline")
    return pipeline.retarget_objects(src, tgt, method=method)


def _retargeted(ext):
    """An R²ET result on the target of :func:`_pair`: (target, its result action, the action's
    balance cache, the target's balance settings)."""
    balance = _ext(ext, "blender.balance")
    src, tgt = _pair()
    _run(ext, src, tgt)
    action = tgt.animation_data.action
    return tgt, action, balance.load_cache(action), tgt.r2et_balance


def _joints_are(balance, settings, mode: str, **values) -> bool:
    """Whether every joint's balance has ``mode`` and ``values`` (e.g. ``weight=0.0``)."""
    return all(getattr(settings, j).mode == mode and all(getattr(getattr(settings, j), k) == v for k, v in values.items())
               for j in balance.BALANCE_JOINTS)


def test_r2et_run_caches_and_a_slider_rewrites_only_the_moved_bones(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    blend = _ext(installed_extension, "core.blend")
    src, tgt = _pair()
    report = _run(installed_extension, src, tgt)
    assert report.method == "r2et" and "balance" not in report.summary()
    action = tgt.animation_data.action
    assert action[balance.METHOD_KEY] == "r2et" and balance.CACHE_KEY in action
    cache = balance.load_cache(action)
    names = {cache.rig.bone_names[b] for b in cache.bones}
    assert names == {"LeftShoulder", "LeftArm", "LeftForeArm", "RightShoulder", "RightArm", "RightForeArm",
                     "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg"}
    assert cache.num_frames == report.frames and np.allclose(cache.frames, 1 + np.arange(cache.num_frames))
    shape = list(blend.BALANCE_JOINTS)
    assert np.abs(cache.q_shape[:, shape] - cache.q_sem[:, shape]).max() > 1e-3, "the shape module must move the limbs"
    # The sliders show the run's settings: the model's strength, learned gates at gain 1.
    settings = tgt.r2et_balance
    assert settings.strength == pytest.approx(0.8)
    assert _joints_are(balance, settings, "learned", gain=1.0)
    # The keys written by the run are the blend of the cached intermediates.
    before = _curves(action)
    _assert_keys(before, _expected_keys(installed_extension, tgt, cache, blend.reblend(cache.info)), cache.frames)

    settings.LeftArm.gain = 0.3
    settings.strength = 0.9
    settings.RightLeg.mode = "fixed"
    settings.RightLeg.weight = 0.75
    assert settings.status == ""
    after = _curves(action)
    weights, modes = {"LeftArm": 0.3, "RightLeg": 0.75}, {"RightLeg": "fixed"}
    expected = _expected_keys(installed_extension, tgt, cache, blend.reblend(cache.info, 0.9, weights, modes))
    _assert_keys(after, expected, cache.frames)
    assert any(np.abs(after[k][1] - before[k][1]).max() > 1e-3 for k in expected if "LeftArm" in k[0])
    bpy.context.scene.frame_set(5)  # the shown pose follows the new keys
    pb = tgt.pose.bones["LeftArm"]
    key = ('pose.bones["LeftArm"].rotation_quaternion', 0)
    assert pb.rotation_quaternion[0] == pytest.approx(float(np.interp(5.0, *after[key])), abs=1e-6)
    settings.LeftArm.gain = 1.2
    bpy.context.view_layer.update()  # without a frame change
    assert pb.rotation_quaternion[0] == pytest.approx(float(np.interp(5.0, *_curves(action)[key])), abs=1e-6)
    settings.LeftArm.gain = 0.3
    after = _curves(action)
    assert set(after) == set(before)
    for key, (f, v) in before.items():
        if key not in expected:  # every other curve (other bones, locations) is untouched
            assert np.array_equal(after[key][0], f) and np.array_equal(after[key][1], v), key


def test_a_slider_rewrites_only_the_curves_whose_keys_change(scene, installed_extension):
    import json

    import bpy

    balance = _ext(installed_extension, "blender.balance")
    blend = _ext(installed_extension, "core.blend")
    tgt, action, cache, settings = _retargeted(installed_extension)
    settings.LeftArm.gain = 0.5  # the first re-blend rewrites every moved curve (the run's keys have no record)
    assert settings.status == ""
    record = json.loads(action[balance.CACHE_KEY]["written"])
    expected = _expected_keys(installed_extension, tgt, cache, blend.reblend(cache.info, 0.8, {"LeftArm": 0.5}))
    assert set(record) == {f"{p}|{i}" for p, i in expected}
    # Hand edits of a LeftArm and a LeftLeg key, then a LeftArm slider move: LeftArm's curves are
    # rewritten, every other curve keeps its keys (the LeftLeg edit included).
    from bpy_extras import anim_utils

    cb = anim_utils.action_get_channelbag_for_slot(action, tgt.animation_data.action_slot)
    for bone in ("LeftArm", "LeftLeg"):
        kp = cb.fcurves.find(f'pose.bones["{bone}"].rotation_quaternion', index=1).keyframe_points[3]
        kp.co = (kp.co[0], kp.co[1] + 0.5)
    before = _curves(action)
    settings.LeftArm.gain = 0.7
    assert settings.status == ""
    after = _curves(action)
    expected = _expected_keys(installed_extension, tgt, cache, blend.reblend(cache.info, 0.8, {"LeftArm": 0.7}))
    arm_keys = {k for k in expected if '"LeftArm"' in k[0]}
    _assert_keys({k: after[k] for k in arm_keys}, {k: expected[k] for k in arm_keys}, cache.frames)
    for key, (f, v) in before.items():
        if key not in arm_keys:
            assert np.array_equal(after[key][1], v), key
    leg = ('pose.bones["LeftLeg"].rotation_quaternion', 1)
    assert abs(after[leg][1][3] - expected[leg][3]) > 0.4  # the hand edit is still there
    report = balance.reblend_object(tgt)  # nothing changed since: nothing rewritten
    assert (report.curves, report.keys) == (0, 0)
    # The Re-blend button rewrites them all: the edit goes.
    assert bpy.ops.r2et.balance(preset="current", target="Tgt") == {"FINISHED"}
    _assert_keys(_curves(action), expected, cache.frames)


def _handles(action) -> dict:
    """Every rotation curve's left and right handles, flat float32 arrays."""
    from bpy_extras import anim_utils

    slot = next(iter(action.slots))
    out = {}
    for fc in anim_utils.action_get_channelbag_for_slot(action, slot).fcurves:
        n = len(fc.keyframe_points)
        hl, hr = np.empty(2 * n, np.float32), np.empty(2 * n, np.float32)
        fc.keyframe_points.foreach_get("handle_left", hl)
        fc.keyframe_points.foreach_get("handle_right", hr)
        out[(fc.data_path, fc.array_index)] = np.concatenate([hl, hr])
    return out


def test_a_slider_writes_keys_at_once_and_handles_when_it_rests(scene, installed_extension, tmp_path):
    import bpy

    keys_mod = _ext(installed_extension, "blender.balance_keys")
    blend = _ext(installed_extension, "core.blend")
    tgt, action, cache, settings = _retargeted(installed_extension)
    settings.strength = 0.6  # every moved curve now has a record
    keys_mod.defer_without_event_loop = True  # as in the UI (no timer fires here)
    try:
        settings.strength = 0.4
        assert settings.status == ""
        # the keys are there at once ...
        expected = _expected_keys(installed_extension, tgt, cache, blend.reblend(cache.info, 0.4, {}))
        _assert_keys(_curves(action), expected, cache.frames)
        pending = keys_mod.pending_handles()["Tgt"]
        assert pending == {f"{p}|{i}" for p, i in expected}
        stale = _handles(action)
        # ... the handles once it rests (here: called; in Blender a timer, and before a save)
        keys_mod.flush_handles()
        assert keys_mod.pending_handles() == {}
        fresh = _handles(action)
        assert any(not np.array_equal(stale[k], fresh[k]) for k in expected)
        for fc in anim_utils_curves(action):
            fc.update()
        assert all(np.array_equal(fresh[k], v) for k, v in _handles(action).items())  # the same as update()'s
        # a save writes the handles first
        settings.strength = 0.3
        assert keys_mod.pending_handles()
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "rested.blend"), copy=True)
        assert keys_mod.pending_handles() == {}
    finally:
        keys_mod.defer_without_event_loop = False
        keys_mod.flush_handles()


def anim_utils_curves(action):
    from bpy_extras import anim_utils

    return list(anim_utils.action_get_channelbag_for_slot(action, next(iter(action.slots))).fcurves)


def test_buttons(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    blend = _ext(installed_extension, "core.blend")
    src, tgt = _pair()
    _run(installed_extension, src, tgt)
    action = tgt.animation_data.action
    cache = balance.load_cache(action)
    original = _curves(action)
    shape = list(blend.BALANCE_JOINTS)
    settings = tgt.r2et_balance

    assert bpy.ops.r2et.balance(preset="semantics", target="Tgt") == {"FINISHED"}
    assert _joints_are(balance, settings, "fixed", weight=0.0)
    semantic = cache.q_sem.copy()
    _assert_keys(_curves(action), _expected_keys(installed_extension, tgt, cache, semantic), cache.frames)

    bpy.context.scene.r2et.target = tgt  # the panel's target (no argument)
    assert bpy.ops.r2et.balance(preset="shape") == {"FINISHED"}
    assert _joints_are(balance, settings, "fixed", weight=1.0)
    shaped = cache.q_sem.copy()
    shaped[:, shape] = cache.q_shape[:, shape]
    _assert_keys(_curves(action), _expected_keys(installed_extension, tgt, cache, shaped), cache.frames)

    settings.strength = 0.2
    assert bpy.ops.r2et.balance(preset="learned", target="Tgt") == {"FINISHED"}
    assert settings.strength == pytest.approx(0.8)
    assert _joints_are(balance, settings, "learned", gain=1.0)
    back = _curves(action)
    for key, (f, v) in original.items():  # the run's own keys again
        assert np.abs(back[key][1] - v).max() < TOL, key


def test_animated_settings_blend_per_frame(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    blend = _ext(installed_extension, "core.blend")
    src, tgt = _pair()
    _run(installed_extension, src, tgt)
    action = tgt.animation_data.action
    cache = balance.load_cache(action)
    t = cache.num_frames
    settings = tgt.r2et_balance
    # Keys on the sliders go into the result action (the object's action and slot).
    settings.LeftForeArm.mode = "fixed"
    for frame, value in ((1, 0.0), (t, 1.0)):
        settings.LeftForeArm.weight = value
        settings.LeftForeArm.keyframe_insert("weight", frame=frame)
    for frame, value in ((1, 1.0), (t, 0.0)):
        settings.strength = value
        settings.keyframe_insert("strength", frame=frame)
    curves = _curves(action)
    for path in ("r2et_balance.LeftForeArm.weight", "r2et_balance.strength"):
        assert (path, 0) in curves
    from bpy_extras import anim_utils

    cb = anim_utils.action_get_channelbag_for_slot(action, tgt.animation_data.action_slot)
    for fc in cb.fcurves:
        if fc.data_path.startswith("r2et_balance"):
            for kp in fc.keyframe_points:
                kp.interpolation = "LINEAR"
    assert balance.animated_paths(tgt) == ["r2et_balance.LeftForeArm.weight", "r2et_balance.strength"]

    assert bpy.ops.r2et.balance(preset="current", target="Tgt") == {"FINISHED"}
    ramp = (cache.frames - 1.0) / (t - 1.0)
    weights = np.ones((t, 22))
    weights[:, 16] = ramp  # LeftForeArm
    fixed = np.zeros((t, 22), bool)
    fixed[:, 16] = True
    rotations = blend.blend_numpy_per_frame(cache.q_sem, cache.q_shape, cache.w, 1.0 - ramp, weights, fixed)
    expected = _expected_keys(installed_extension, tgt, cache, rotations)
    _assert_keys(_curves(action), expected, cache.frames)
    # Frame by frame it is the ordinary blend with that frame's slider values.
    for f in (0, t // 2, t - 1):
        one = blend.blend_numpy(cache.q_sem[f], cache.q_shape[f], cache.w[f], 1.0 - ramp[f],
                                {"LeftForeArm": ramp[f]}, {"LeftForeArm": "fixed"})
        assert np.abs(one - rotations[f]).max() < 1e-12
    # A muted F-curve is not used: the slider's value is.
    fc = cb.fcurves.find("r2et_balance.strength")
    fc.mute = True
    assert bpy.ops.r2et.balance(preset="current", target="Tgt") == {"FINISHED"}
    static = blend.blend_numpy_per_frame(cache.q_sem, cache.q_shape, cache.w, settings.strength, weights, fixed)
    _assert_keys(_curves(action), _expected_keys(installed_extension, tgt, cache, static), cache.frames)
    # The buttons apply to the whole clip: they remove the balance keys of this action.
    assert bpy.ops.r2et.balance(preset="semantics", target="Tgt") == {"FINISHED"}
    assert balance.animated_paths(tgt) == []
    _assert_keys(_curves(action), _expected_keys(installed_extension, tgt, cache, cache.q_sem), cache.frames)


def test_save_reopen_keeps_settings_and_cache(scene, installed_extension, tmp_path):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    blend = _ext(installed_extension, "core.blend")
    src, tgt = _pair()
    _run(installed_extension, src, tgt)
    settings = tgt.r2et_balance
    settings.LeftArm.gain = 1.6
    settings.RightShoulder.mode = "fixed"
    settings.RightShoulder.weight = 0.25
    settings.keyframe_insert("strength", frame=1)
    cache = balance.load_cache(tgt.animation_data.action)
    keys = _curves(tgt.animation_data.action)
    path = tmp_path / "balanced.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Tgt" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(path))

    tgt = bpy.data.objects["Tgt"]
    settings = tgt.r2et_balance
    assert settings.LeftArm.gain == pytest.approx(1.6)
    assert settings.RightShoulder.mode == "fixed" and settings.RightShoulder.weight == pytest.approx(0.25)
    assert balance.animated_paths(tgt) == ["r2et_balance.strength"]
    action = tgt.animation_data.action
    again = balance.load_cache(action)
    for name in ("q_sem", "q_shape", "w", "root_positions", "frames"):
        assert np.array_equal(getattr(again, name), getattr(cache, name)), name
    assert again.rig.bone_names == cache.rig.bone_names and again.bones == cache.bones
    assert np.array_equal(again.rig.alignment, cache.rig.alignment)
    for key, (f, v) in keys.items():
        assert np.array_equal(_curves(action)[key][1], v), key
    # Re-blending still works after the reopen.
    settings.LeftArm.gain = 0.5
    assert settings.status == ""
    expected = _expected_keys(installed_extension, tgt, again, blend.reblend(
        again.info, 0.8, {"LeftArm": 0.5, "RightShoulder": 0.25}, {"RightShoulder": "fixed"}))
    _assert_keys(_curves(action), expected, again.frames)


def test_copy_result_says_so_and_changes_nothing(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    src, tgt = _pair()
    _run(installed_extension, src, tgt, method="copy")
    action = tgt.animation_data.action
    assert action[balance.METHOD_KEY] == "copy" and balance.CACHE_KEY not in action
    ok, message = balance.panel_state(tgt)
    assert not ok and "Copy result" in message
    keys = _curves(action)
    with pytest.raises(RuntimeError, match="is a Copy result: it holds no R²ET intermediates"):
        bpy.ops.r2et.balance(preset="semantics", target="Tgt")
    tgt.r2et_balance.LeftArm.gain = 0.2  # the callback keeps the reason, changes nothing
    assert "Copy result" in tgt.r2et_balance.status
    after = _curves(action)
    assert after.keys() == keys.keys() and all(np.array_equal(after[k][1], keys[k][1]) for k in keys)
    # The panel shows the message instead of sliders.
    layout = _draw_panel(installed_extension, tgt)
    assert any("Copy result" in text for kind, text in layout.calls if kind == "label")
    assert not any(kind == "prop" for kind, _ in layout.calls)
    # An R²ET run onto the same target: the message goes once a slider re-blends fine.
    _run(installed_extension, src, tgt)
    assert balance.panel_state(tgt)[0]
    tgt.r2et_balance.LeftArm.gain = 0.4
    assert tgt.r2et_balance.status == ""


def test_source_and_previous_actions_are_never_touched(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    src, tgt = _pair()
    source_action = src.animation_data.action
    _run(installed_extension, src, tgt)
    first = tgt.animation_data.action
    report = _run(installed_extension, src, tgt)
    assert report.previous_action == first.name and balance.CACHE_KEY in first
    current = tgt.animation_data.action
    snap = {a.name: _curves(a) for a in (source_action, first)}
    settings = tgt.r2et_balance
    settings.LeftArm.gain = 0.1
    settings.LeftLeg.mode = "fixed"
    for preset in ("semantics", "shape", "learned", "current"):
        assert bpy.ops.r2et.balance(preset=preset, target="Tgt") == {"FINISHED"}
    for action in (source_action, first):
        now = _curves(action)
        assert now.keys() == snap[action.name].keys()
        for key, (f, v) in snap[action.name].items():
            assert np.array_equal(now[key][0], f) and np.array_equal(now[key][1], v), (action.name, key)
    assert tgt.animation_data.action == current and src.animation_data.action == source_action
    # The source cannot be balanced (its action is no result).
    with pytest.raises(RuntimeError, match="was not made by R²ET"):
        bpy.ops.r2et.balance(preset="current", target="Src")


def test_errors_are_one_line_and_leave_the_keys(scene, installed_extension):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    src, tgt = _pair()
    with pytest.raises(RuntimeError, match="has no action to balance"):
        bpy.ops.r2et.balance(preset="current", target="Tgt")
    with pytest.raises(RuntimeError, match="No object named 'Nope'"):
        bpy.ops.r2et.balance(preset="shape", target="Nope")
    _run(installed_extension, src, tgt)
    action = tgt.animation_data.action
    keys = _curves(action)

    def unchanged():
        now = _curves(action)
        return now.keys() == keys.keys() and all(np.array_equal(now[k][1], keys[k][1]) for k in keys)

    meta = action[balance.CACHE_KEY]["meta"]
    action[balance.CACHE_KEY]["meta"] = meta.replace('"version": 1', '"version": 99')
    with pytest.raises(RuntimeError, match="from another version"):
        bpy.ops.r2et.balance(preset="shape", target="Tgt")
    assert unchanged()
    action[balance.CACHE_KEY]["meta"] = meta
    del action[balance.CACHE_KEY]["q_shape"]
    with pytest.raises(RuntimeError, match="damaged"):
        bpy.ops.r2et.balance(preset="shape", target="Tgt")
    assert unchanged() and tgt.r2et_balance.LeftArm.mode == "learned"
    # The result action given to another armature (other bone names).
    _run(installed_extension, src, tgt)
    action = tgt.animation_data.action
    keys = _curves(action)
    other, _ = rigs.build_character("ue", "T", name="Other", with_mesh=False, location=(2, 0, 0))
    ad = other.animation_data_create()
    ad.action = action
    ad.action_slot = action.slots[0]
    with pytest.raises(RuntimeError, match="was made for another armature: 'Other' has no bone 'Hips'"):
        bpy.ops.r2et.balance(preset="shape", target="Other")
    assert unchanged() and other.r2et_balance.LeftArm.mode == "learned"


class _Layout:
    """Records what a panel draws (headless: no real UI layout)."""

    def __init__(self, calls=None):
        self.calls = [] if calls is None else calls
        self.enabled = True
        self.scale_y = 1.0

    def _child(self, *_a, **_k):
        return _Layout(self.calls)

    row = column = box = split = _child

    def label(self, text="", **_k):
        self.calls.append(("label", text))

    def prop(self, data, name, **_k):
        self.calls.append(("prop", f"{getattr(data, 'name', '')}.{name}" if hasattr(data, "mode") else name))

    def operator(self, idname, **_k):
        props = type("Props", (), {})()
        self.calls.append(("operator", (idname, props)))
        return props


def _draw_panel(ext, obj):
    import bpy

    bpy.context.scene.r2et.target = obj
    panel = _ext(ext, "blender.ui.view3d_sidebar").R2ET_PT_balance
    fake = type("Fake", (), {})()
    fake.layout = _Layout()
    panel.draw(fake, bpy.context)
    return fake.layout


def test_panel_boxes(scene, installed_extension):
    src, tgt = _pair()
    _run(installed_extension, src, tgt)
    tgt.r2et_balance.RightLeg.mode = "fixed"
    calls = _draw_panel(installed_extension, tgt).calls
    labels = [t for k, t in calls if k == "label"]
    assert [t for t in labels if t in ("Left Arm", "Right Arm", "Left Leg", "Right Leg")] == [
        "Left Arm", "Right Arm", "Left Leg", "Right Leg"]
    for part in ("Shoulder", "Upper Arm", "Forearm", "Thigh", "Shin"):
        assert part in labels
    props = [t for k, t in calls if k == "prop"]
    assert props[0] == "strength"
    assert props.count("mode") == 0 and sum(p.endswith(".mode") for p in props) == 10
    assert sum(p.endswith(".gain") for p in props) == 9 and sum(p.endswith(".weight") for p in props) == 1
    ops = [(t[0], t[1].preset) for k, t in calls if k == "operator"]
    assert ops == [("r2et.balance", "semantics"), ("r2et.balance", "shape"), ("r2et.balance", "learned"),
                   ("r2et.balance", "current")]


def test_settings_are_animatable_and_go_with_the_addon(installed_extension, empty_scene):
    import bpy

    balance = _ext(installed_extension, "blender.balance")
    settings_rna = bpy.types.Object.bl_rna.properties["r2et_balance"].fixed_type
    assert settings_rna.properties["strength"].is_animatable
    assert (settings_rna.properties["strength"].hard_min, settings_rna.properties["strength"].hard_max) == (0.0, 1.0)
    joints = sorted(p.identifier for p in settings_rna.properties if p.type == "POINTER" and p.identifier != "rna_type")
    assert joints == sorted(balance.BALANCE_JOINTS)
    joint_rna = settings_rna.properties["LeftArm"].fixed_type
    for name, lo, hi in (("gain", 0.0, 2.0), ("weight", 0.0, 1.0)):
        prop = joint_rna.properties[name]
        assert prop.is_animatable and (prop.hard_min, prop.hard_max) == (lo, hi)
    assert joint_rna.properties["mode"].is_animatable
    assert [i.identifier for i in joint_rna.properties["mode"].enum_items] == ["learned", "fixed"]
    assert bpy.types.R2ET_PT_balance.bl_parent_id == "R2ET_PT_retarget"
    name = installed_extension.__name__
    try:
        assert bpy.ops.preferences.addon_disable(module=name) == {"FINISHED"}
        assert not hasattr(bpy.types.Object, "r2et_balance")
        assert not hasattr(bpy.types, "R2ET_PT_balance") and not hasattr(bpy.types, "R2ET_OT_balance")
    finally:
        if name not in bpy.context.preferences.addons:
            assert bpy.ops.preferences.addon_enable(module=name) == {"FINISHED"}
    assert hasattr(bpy.types.Object, "r2et_balance") and hasattr(bpy.types, "R2ET_PT_balance")
