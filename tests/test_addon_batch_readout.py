"""The quality readout (Copy vs the result, the benchmark's measures) and ``r2et.retarget_batch``."""
from __future__ import annotations

import time

import numpy as np
import pytest

import rigs


@pytest.fixture
def scene(installed_extension, empty_scene):
    return empty_scene


def _ext(installed_extension, sub):
    import importlib

    return importlib.import_module(f"{installed_extension.__name__}.{sub}")


def _animate(arm, name, amount=0.3, frames=(1, 9, 17)):
    """A small action on ``arm`` (arms swinging in towards the torso), renamed ``name``."""
    import bpy

    if arm.animation_data is not None:
        arm.animation_data.action = None
    for i, f in enumerate(frames):
        for bone, sign in (("LeftArm", 1.0), ("RightArm", -1.0)):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            a = amount * i
            pb.rotation_quaternion = (np.cos(a / 2), 0.0, 0.0, sign * np.sin(a / 2))
            pb.keyframe_insert("rotation_quaternion", frame=f)
    for bone in ("LeftArm", "RightArm"):
        arm.pose.bones[bone].rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    action = arm.animation_data.action
    action.name = name
    bpy.context.view_layer.update()
    return action


def _pair():
    src, _ = rigs.build_character("mixamo", "T", name="Src", location=(-1.5, 0, 0), resolution=0.6)
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", height=1.6, arm_scale=1.1, resolution=0.6)
    return src, tgt


def _choose(source, target, method="copy"):
    import bpy

    s = bpy.context.scene.r2et
    s.source, s.target, s.method = source, target, method


# --- readout through the pipeline and the operator --------------------------------------------------


def test_readout_in_report_and_panel(scene, installed_extension):
    import bpy

    pipeline = _ext(installed_extension, "blender.pipeline")
    src, tgt = _pair()
    _animate(src, "Wave")
    report = pipeline.retarget_objects(src, tgt, method="copy", readout=True)
    ro = report.info["readout"]
    assert ro is not None and ro["frames"] > 0
    assert ro["contact_definition"] == "source_contact"  # the source has a mesh
    for part in ("copy", "result"):
        assert 0.0 <= ro[part]["penetration_pct"] <= 100.0
    assert ro["result"] == ro["copy"]  # the method is Copy
    assert "penetration" in report.summary() and "→" in report.readout_line
    # Without the readout: nothing measured, no line.
    plain = pipeline.retarget_objects(src, tgt, method="copy")
    assert "readout" not in plain.info and "penetration" not in plain.summary()

    _choose(src, tgt)
    bpy.context.scene.r2et.show_readout = True
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert "penetration" in bpy.context.scene.r2et.last_readout
    assert "penetration" in bpy.context.scene.r2et.last_report
    bpy.context.scene.r2et.show_readout = False
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert bpy.context.scene.r2et.last_readout == ""


def test_readout_none_without_mesh(scene, installed_extension):
    pipeline = _ext(installed_extension, "blender.pipeline")
    src, _ = rigs.build_character("mixamo", "T", name="Src", with_mesh=False, location=(-1.5, 0, 0))
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", with_mesh=False)
    _animate(src, "Wave")
    report = pipeline.retarget_objects(src, tgt, method="copy", readout=True)
    assert report.info["readout"] is None
    assert "no readout" in report.summary()


# --- core: same numbers as the benchmark's functions ------------------------------------------------


def _core_characters(installed_extension):
    """A source (with its mesh) and a target read from the scene as core Characters, and a
    motion with the arms pushed into the torso."""
    import bpy

    scene_reader = _ext(installed_extension, "blender.scene_reader")
    src, tgt = _pair()
    _animate(src, "Hug", amount=0.75)  # up to 90° down and in: the arms cross the torso
    motion, rig = scene_reader.read_motion(src)
    motion.source = scene_reader.read_character(src, rig=rig)
    character = scene_reader.read_character(tgt)
    bpy.context.view_layer.update()
    return motion, character


def test_clip_readout_matches_metrics(scene, installed_extension):
    readout = _ext(installed_extension, "core.readout")
    metrics = _ext(installed_extension, "core.metrics")
    methods = _ext(installed_extension, "core.methods")
    motion, ch = _core_characters(installed_extension)
    copy = methods.Copy().retarget(motion, ch)
    # A "result" that pushes the arms further in than Copy (differs from Copy on purpose).
    res = methods.Copy().retarget(motion, ch)
    res.rotations = res.rotations.copy()
    res.method = "pushed"
    res.root_positions = res.root_positions + np.array([0.0, -0.02, 0.0])

    ro = readout.clip_readout(motion, ch, res, frame_step=1, max_frames=motion.num_frames)
    frames = np.arange(motion.num_frames)
    # the readout's measures: the benchmark's, with the numpy-only inside test and distance
    geo = metrics.BodyGeometry.of(ch.vertices, ch.faces, ch.weights, ch.offsets, inside="ray")
    src = motion.source
    sgeo = metrics.BodyGeometry.of(src.vertices, src.faces, src.weights, src.offsets, inside="ray")
    posed_a, _ = metrics.pose_mesh(sgeo, motion.rotations, motion.root_positions, src.offsets)
    touching = {k: v <= metrics.CONTACT_CM for k, v in metrics.mesh_measures(sgeo, posed_a, frames).hand_distance.items()}
    for name, r in (("copy", copy), ("result", res)):
        posed, _ = metrics.pose_mesh(geo, r.rotations, r.root_positions, ch.offsets)
        m = metrics.mesh_measures(geo, posed, frames, hands_at=touching)
        pct = 100.0 * sum(v.sum() for v in m.inside.values()) / sum(m.counted[k] * len(frames) for k in m.inside)
        assert ro[name]["penetration_pct"] == pytest.approx(pct, abs=1e-9)
        c = [m.hand_distance[k][i] for k in touching for i in np.flatnonzero(touching[k])]
        if c:
            assert ro[name]["contact_cm"] == pytest.approx(float(np.mean(c)), abs=1e-9)
        else:
            assert ro[name]["contact_cm"] is None
    assert ro["copy"]["penetration_pct"] > 0.0, "the arms pushed into the torso must penetrate"
    # Without the performer's body: the Copy-near-body definition.
    motion.source = None
    ro2 = readout.clip_readout(motion, ch, copy, frame_step=1, max_frames=motion.num_frames)
    assert ro2["contact_definition"] == "copy_near_body"
    assert ro2["copy"]["penetration_pct"] == pytest.approx(ro["copy"]["penetration_pct"])
    assert ro2["result"] == ro2["copy"]


def test_sample_frames_and_speed(scene, installed_extension):
    readout = _ext(installed_extension, "core.readout")
    methods = _ext(installed_extension, "core.methods")
    f = readout.sample_frames(1000, 4, 200)
    assert len(f) <= 200 and f[0] == 0 and f[-1] == 999 and np.all(np.diff(f) > 0)
    assert list(readout.sample_frames(10, 4, 200)) == [0, 4, 8]
    motion, ch = _core_characters(installed_extension)
    # A 1,000-frame clip (the short one, repeated).
    reps = -(-1000 // motion.num_frames)
    motion.rotations = np.tile(motion.rotations, (reps, 1, 1))[:1000]
    motion.root_positions = np.tile(motion.root_positions, (reps, 1))[:1000]
    res = methods.Copy().retarget(motion, ch)
    t0 = time.perf_counter()
    ro = readout.clip_readout(motion, ch, res)
    assert ro["frames"] == readout.READOUT_FRAMES and ro["clip_frames"] == 1000  # the default cap
    assert time.perf_counter() - t0 < 20.0


# --- batch ------------------------------------------------------------------------------------------


def _snapshot():
    import bpy

    objects = {}
    for ob in bpy.data.objects:
        ad = ob.animation_data
        objects[ob.name] = (ad.action.name if ad is not None and ad.action is not None else None,
                            ad.action_slot.identifier if ad is not None and ad.action_slot is not None else None)
    return {"objects": objects, "actions": sorted(a.name for a in bpy.data.actions),
            "last_report": bpy.context.scene.r2et.last_report}


def _batch_scene():
    src, tgt = _pair()
    walk = _animate(src, "Walk")
    wave = _animate(src, "Wave", amount=0.2)
    src.animation_data.action = walk
    return src, tgt, walk, wave


def test_batch_two_actions(scene, installed_extension):
    import bpy

    src, tgt, walk, wave = _batch_scene()
    slot = src.animation_data.action_slot
    _choose(src, tgt)
    n = len(bpy.data.actions)
    assert bpy.ops.r2et.retarget_batch(actions="Walk, Wave") == {"FINISHED"}
    assert len(bpy.data.actions) == n + 2
    assert "Walk → Tgt" in bpy.data.actions and "Wave → Tgt" in bpy.data.actions
    assert tgt.animation_data.action.name == "Wave → Tgt"
    assert bpy.data.actions["Walk → Tgt"].use_fake_user
    assert src.animation_data.action == walk and src.animation_data.action_slot == slot
    settings = bpy.context.scene.r2et
    assert "2 of 2" in settings.last_report
    assert settings.last_readout.count("penetration") == 2
    # The UI's choice: every action with a slot for the source (results are not sources).
    assert bpy.ops.r2et.retarget_batch(scope="OBJECT") == {"FINISHED"}
    assert "2 of 2" in settings.last_report
    assert src.animation_data.action == walk


def test_batch_partial_failure(scene, installed_extension):
    import bpy

    batch = _ext(installed_extension, "blender.operators.retarget_batch")
    src, tgt, walk, wave = _batch_scene()
    empty = bpy.data.actions.new("Empty")
    _choose(src, tgt)
    reports = []

    class Fake:
        source = target = method = ""
        actions = "Walk,Empty"
        scope = "OBJECT"

        def report(self, kind, msg):
            reports.append((set(kind), msg))

    assert batch.R2ET_OT_retarget_batch.execute(Fake(), bpy.context) == {"FINISHED"}
    assert "Walk → Tgt" in bpy.data.actions and "Empty → Tgt" not in bpy.data.actions
    warnings = [m for k, m in reports if k == {"WARNING"}]
    assert len(warnings) == 1 and "Empty" in warnings[0] and "1 of 2" in warnings[0], reports
    assert src.animation_data.action == walk
    assert empty.name == "Empty"


def test_batch_all_fail_cancels(scene, installed_extension):
    import bpy

    src, tgt, walk, wave = _batch_scene()
    bpy.data.actions.new("Empty")
    bpy.data.actions.new("Blank")
    _choose(src, tgt)
    before = _snapshot()
    with pytest.raises(RuntimeError, match="No action could be retargeted"):
        bpy.ops.r2et.retarget_batch(actions="Empty,Blank")
    assert _snapshot() == before
    with pytest.raises(RuntimeError, match="No action named 'Nope'"):
        bpy.ops.r2et.retarget_batch(actions="Walk,Nope")
    assert _snapshot() == before
