"""The modal ``r2et.retarget`` (what ``invoke`` starts from the UI) and its undo step.

Headless, no event loop runs: the state machine (``blender.pipeline.RetargetJob``) and the
operator's modal handler (``operators.retarget.start_modal`` / ``modal_step``, which
``R2ET_OT_retarget.invoke`` / ``.modal`` call) are driven directly with stand-in events. A
cancelled run — at any step, in the middle of reading the action or of inference — must leave the
scene exactly as it was.
"""
from __future__ import annotations

import hashlib
import importlib
import threading
import time
import types

import numpy as np
import pytest

import rigs

FRAMES = 450  # more than two of the frame-by-frame reader's chunks (READ_CHUNK = 200)


@pytest.fixture
def scene(installed_extension, empty_scene):
    return empty_scene


def _ext(installed_extension, sub):
    return importlib.import_module(f"{installed_extension.__name__}.{sub}")


def _animate(arm, frames=(1, FRAMES)):
    import bpy

    for bone, sign in (("LeftArm", 1.0), ("RightArm", -1.0), ("Hips", 0.3)):
        pb = arm.pose.bones[bone]
        pb.rotation_mode = "QUATERNION"
        for i, f in enumerate(frames):
            a = 0.6 * i
            pb.rotation_quaternion = (np.cos(a / 2), 0.0, 0.0, sign * np.sin(a / 2))
            pb.keyframe_insert("rotation_quaternion", frame=f)
        pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    return arm.animation_data.action


def _pair(target_action: bool = True):
    """Source with its mesh and an action of FRAMES frames; target with its mesh and (by
    default) an action of its own, so "the old action stays assigned" is checked."""
    import bpy

    src, _ = rigs.build_character("mixamo", "T", name="Src", location=(-1.5, 0, 0), resolution=0.6)
    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", height=1.6, arm_scale=1.1, resolution=0.6)
    _animate(src).name = "Walk"
    if target_action:
        _animate(tgt, frames=(1, 20)).name = "TgtOld"
    bpy.context.scene.frame_set(7)
    return src, tgt


def _frame_by_frame(src):
    """A constraint that changes nothing but sends the read to frame_set (chunks of READ_CHUNK
    frames, with progress and cancel points between them) instead of the bulk F-curve reader."""
    src.pose.bones["Spine"].constraints.new("LIMIT_ROTATION")  # no axis limited: the pose is unchanged


def _choose(source, target, method="copy"):
    import bpy

    s = bpy.context.scene.r2et
    s.source, s.target, s.method = source, target, method


def _keys_digest(action) -> str:
    h = hashlib.sha1()
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    h.update(f"{fc.data_path}[{fc.array_index}]".encode())
                    h.update(co.tobytes())
    return h.hexdigest()


def _keys(action) -> dict:
    out = {}
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    out[(fc.data_path, fc.array_index)] = co
    return out


def _same_keys(a, b, atol=1e-6) -> bool:
    """The same curves and keys; values to ``atol`` (numpy's BLAS may differ in the last bit
    from run to run, which can flip a float32 key)."""
    ka, kb = _keys(a), _keys(b)
    return ka.keys() == kb.keys() and all(ka[k].shape == kb[k].shape and np.allclose(ka[k], kb[k], rtol=0, atol=atol)
                                          for k in ka)


def _snapshot():
    """Everything a cancelled run must leave as it was."""
    import bpy

    scene = bpy.context.scene
    scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)  # poses of newly assigned actions
    objects = {}
    for ob in bpy.data.objects:
        ad = ob.animation_data
        objects[ob.name] = (
            ad.action.name if ad is not None and ad.action is not None else None,
            ad.action_slot.identifier if ad is not None and ad.action_slot is not None else None,
            tuple(round(c, 6) for c in ob.matrix_world.col[3]),
            tuple((m.name, m.show_viewport, m.show_render) for m in ob.modifiers),
            {pb.name: tuple(round(v, 6) + 0.0 for v in (*pb.rotation_quaternion, *pb.location)) for pb in ob.pose.bones}
            if ob.pose else {},
        )
    actions = {a.name: (a.use_fake_user, a.users, tuple(a.frame_range), _keys_digest(a)) for a in bpy.data.actions}
    return {"objects": objects, "actions": actions, "frame": (scene.frame_current, scene.frame_subframe),
            "last_report": scene.r2et.last_report, "names": sorted(bpy.data.objects.keys())}


def _short(v):
    """Pose tuples: only the bones that differ are interesting; keep the text short."""
    return str(v)[:300]


def _changes(before, after) -> list[str]:
    """What differs between two snapshots, readably."""
    out = []
    for key in before:
        if isinstance(before[key], dict):
            for name in sorted(set(before[key]) | set(after[key])):
                x, y = before[key].get(name), after[key].get(name)
                if x != y and isinstance(x, tuple) and isinstance(y, tuple) and len(x) == len(y):
                    for i, (a, b) in enumerate(zip(x, y)):
                        if a != b and isinstance(a, dict):
                            out.extend(f"{key}[{name}] pose {bone}: {a.get(bone)} -> {b.get(bone)}"
                                       for bone in a if a.get(bone) != b.get(bone))
                        elif a != b:
                            out.append(f"{key}[{name}][{i}]: {_short(a)} -> {_short(b)}")
                elif x != y:
                    out.append(f"{key}[{name}]: {x} -> {y}")
        elif before[key] != after[key]:
            out.append(f"{key}: {before[key]} -> {after[key]}")
    return out


def _assert_unchanged(before, when=""):
    changes = _changes(before, _snapshot())
    assert not changes, f"the scene changed{' ' + when if when else ''}: " + "; ".join(changes)


def _register(installed_extension, name, factory):
    methods = _ext(installed_extension, "core.methods")
    methods.register_method(name, factory)
    return methods


@pytest.fixture
def random_r2et(installed_extension, tmp_path):
    """``r2et`` on the numpy backend with a randomly initialised cpu-preset network (weights
    exported by the dev package's torch model), small chunks so inference reports progress."""
    import torch

    from r2et_blender.r2et.config import preset_config
    from r2et_blender.r2et.torch_model import R2ET
    from r2et_blender.r2et.model_io import export_numpy

    torch.manual_seed(0)
    path = export_numpy(tmp_path / "random.npz", R2ET(preset_config("cpu")).eval())
    _ext(installed_extension, "core.methods").set_backend("numpy", path, chunk_frames=64)
    yield "r2et"
    _ext(installed_extension, "core.methods").set_backend("auto")  # back to: no weights


# --- the state machine --------------------------------------------------------------------------


@pytest.mark.parametrize("reader", ["bulk", "frame_set"])
def test_job_gives_what_execute_gives(scene, installed_extension, reader):
    import bpy

    pipeline = _ext(installed_extension, "blender.pipeline")
    src, tgt = _pair()
    if reader == "frame_set":
        _frame_by_frame(src)
    job = pipeline.RetargetJob(src, tgt, method="copy", threaded=True)
    seen = []
    while job.step() == "RUNNING":
        seen.append(job.progress)
    assert job.state == "FINISHED", job.error
    stages = [p.stage for p in seen]
    assert stages[0] == "start" and "read" in stages and "bodies" in stages and stages[-1] == "write"
    reads = [(p.done, p.total) for p in seen if p.stage == "read"]
    # The bulk reader reads the whole action at once; frame by frame it reports each chunk.
    assert reads == ([(200, FRAMES), (400, FRAMES), (FRAMES, FRAMES)] if reader == "frame_set"
                     else [(FRAMES, FRAMES)])
    fractions = [p.fraction for p in seen]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] < 1.0
    modal_action = tgt.animation_data.action
    assert modal_action.name == "Walk → Tgt" and job.report.action == modal_action.name
    assert bpy.context.scene.frame_current == 7

    report = pipeline.retarget_objects(src, tgt, method="copy")
    assert _same_keys(bpy.data.actions[report.action], modal_action)


def test_cancel_at_every_step_changes_nothing(scene, installed_extension):
    pipeline = _ext(installed_extension, "blender.pipeline")
    src, tgt = _pair()
    _frame_by_frame(src)  # cancel points inside the read too
    full = pipeline.RetargetJob(src, tgt, method="copy", threaded=False)
    before = _snapshot()
    n = 0
    while full.step() == "RUNNING":
        n += 1
        full_state = _snapshot()
        assert full_state == before, f"the scene differs between steps (after step {n})"
    assert full.state == "FINISHED"
    assert n >= 7
    full_action = full.report.action
    # Undo the finished run by hand, then cancel a fresh run after each of its steps.
    import bpy

    tgt.animation_data.action = bpy.data.actions["TgtOld"]
    bpy.data.actions.remove(bpy.data.actions[full_action])
    bpy.data.actions["TgtOld"].use_fake_user = False
    before = _snapshot()
    for k in range(n + 1):
        job = pipeline.RetargetJob(src, tgt, method="copy", threaded=False)
        for _ in range(k):
            assert job.step() == "RUNNING"
        assert job.cancel() is True and job.state == "CANCELLED"
        assert job.cancel() is False
        _assert_unchanged(before, f"cancelled after {k} steps")


def _gated_method(copy_cls, chunks=4):
    """A test method whose inference waits for the test between chunks (deterministic cancel):
    ``(factory, release semaphore, finished event)``."""
    release, finished = threading.Semaphore(0), threading.Event()

    class Gated:
        name, label, description = "gated", "Gated", "test method"

        def __init__(self):
            self.progress = None

        def retarget(self, motion, character):
            try:
                for i in range(1, chunks + 1):
                    self.progress(i * motion.num_frames // chunks, motion.num_frames)  # raises once cancelled
                    assert release.acquire(timeout=10), "the test never released the chunk"
                return copy_cls().retarget(motion, character)
            finally:
                finished.set()

    return Gated, release, finished


def test_cancel_during_inference_stops_the_worker(scene, installed_extension):
    pipeline = _ext(installed_extension, "blender.pipeline")
    methods = _ext(installed_extension, "core.methods")
    gated, release, finished = _gated_method(methods.Copy)
    methods.register_method("gated", gated)
    try:
        src, tgt = _pair()
        before = _snapshot()
        job = pipeline.RetargetJob(src, tgt, method="gated", threaded=True)
        deadline = time.monotonic() + 20
        while not (job.progress.stage == "infer" and job.progress.done > 0):
            assert job.step() == "RUNNING" and time.monotonic() < deadline
        assert job.progress.done == FRAMES // 4 and job.progress.total == FRAMES
        assert 0.5 < job.progress.fraction < 0.9
        assert job.cancel()
        release.release()  # the worker's next progress call raises Cancelled
        assert finished.wait(10), "the worker did not stop"
        deadline = time.monotonic() + 10
        while any(t.name == "r2et-infer" and t.is_alive() for t in threading.enumerate()):
            assert time.monotonic() < deadline, "the worker thread is still alive"
            time.sleep(0.01)
        _assert_unchanged(before)
    finally:
        methods._REGISTRY.pop("gated", None)


def test_failure_in_the_worker_is_one_line_and_changes_nothing(scene, installed_extension):
    pipeline = _ext(installed_extension, "blender.pipeline")
    errors = _ext(installed_extension, "core.errors")

    class Broken:
        name, label, description = "broken", "Broken", "test method"

        def retarget(self, motion, character):
            raise errors.R2ETError("the network is on strike\n(second line)")

    class Crashing(Broken):
        def retarget(self, motion, character):
            raise ZeroDivisionError("division by zero")

    methods = _register(installed_extension, "broken", Broken)
    methods.register_method("crashing", Crashing)
    try:
        src, tgt = _pair()
        before = _snapshot()
        for name, expect in (("broken", "the network is on strike"),
                             ("crashing", "Retarget failed: ZeroDivisionError: division by zero")):
            job = pipeline.RetargetJob(src, tgt, method=name, threaded=True)
            while job.step() == "RUNNING":
                pass
            assert job.state == "FAILED" and job.error == expect
            _assert_unchanged(before)
    finally:
        methods._REGISTRY.pop("broken", None)
        methods._REGISTRY.pop("crashing", None)


def test_r2et_inference_reports_chunks(scene, installed_extension, random_r2et):
    """The R²ET path (numpy backend, random weights): the pipeline's progress callback sees
    the reader's chunks and the network's chunks; threaded and inline give the same keys; a
    cancel in the middle of inference changes nothing."""
    import bpy

    pipeline = _ext(installed_extension, "blender.pipeline")
    src, tgt = _pair()
    seen = []
    report = pipeline.retarget_objects(src, tgt, method=random_r2et, progress=seen.append)
    assert report.method == "r2et"
    infer = [(p.done, p.total) for p in seen if p.stage == "infer"]
    ends = [min(k, FRAMES) for k in range(64, FRAMES + 64, 64)]  # the skeleton stage, then the shape stage
    chunks = [(e // 2, FRAMES) for e in ends] + [((FRAMES + e) // 2, FRAMES) for e in ends]
    assert infer[:len(chunks)] == chunks, infer
    job = pipeline.RetargetJob(src, tgt, method=random_r2et, threaded=True)
    job.run()
    assert _same_keys(bpy.data.actions[job.report.action], bpy.data.actions[report.action])

    # Cancel once inference has started (whatever chunk it is at): nothing changes.
    before = _snapshot()
    job = pipeline.RetargetJob(src, tgt, method=random_r2et, threaded=True)
    while job.progress.stage != "infer":
        assert job.step() == "RUNNING"
    job.cancel()
    deadline = time.monotonic() + 20
    while any(t.name == "r2et-infer" and t.is_alive() for t in threading.enumerate()):
        assert time.monotonic() < deadline, "the worker did not stop"
        time.sleep(0.01)
    _assert_unchanged(before)


def test_a_progress_callback_that_raises_stops_the_run(scene, installed_extension):
    pipeline = _ext(installed_extension, "blender.pipeline")
    progress = _ext(installed_extension, "blender.progress")
    src, tgt = _pair()
    before = _snapshot()

    def stop_in_the_middle_of_reading(p):
        if p.stage == "read" and p.done >= 200:
            raise progress.Cancelled("stopped by the caller")

    with pytest.raises(progress.Cancelled, match="stopped by the caller"):
        pipeline.retarget_objects(src, tgt, method="copy", progress=stop_in_the_middle_of_reading)
    _assert_unchanged(before)


# --- the operator's modal handler ------------------------------------------------------------------


def _op(**kw):
    reports = []
    op = types.SimpleNamespace(source="", target="", method="",
                               report=lambda kind, msg: reports.append((set(kind), msg)))
    for k, v in kw.items():
        setattr(op, k, v)
    return op, reports


TIMER = types.SimpleNamespace(type="TIMER", value="NOTHING")


def test_modal_runs_to_the_end_on_timer_events(scene, installed_extension):
    import bpy

    retarget = _ext(installed_extension, "blender.operators.retarget")
    src, tgt = _pair()
    _choose(src, tgt)
    op, reports = _op()
    retarget.start_modal(op, bpy.context)
    assert "Esc to cancel" in op._r2et_run.ui.line and op._r2et_run.ui.timer is not None
    # Other events: navigation passes through, the rest is held back (the scene must not change).
    def event(kind, value="NOTHING"):
        return retarget.modal_step(op, bpy.context, types.SimpleNamespace(type=kind, value=value))

    assert event("MOUSEMOVE") == {"PASS_THROUGH"}
    assert event("Z", "PRESS") == {"RUNNING_MODAL"}
    assert event("TIMER_REPORT") == {"PASS_THROUGH"}
    lines = []
    for _ in range(10_000):
        result = retarget.modal_step(op, bpy.context, TIMER)
        lines.append(op._r2et_run.ui.line)
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"FINISHED"}
    assert op._r2et_run.ui.timer is None
    assert reports and reports[-1][0] == {"INFO"} and "Walk → Tgt" in reports[-1][1]
    assert bpy.context.scene.r2et.last_report == reports[-1][1]
    assert tgt.animation_data.action.name == "Walk → Tgt"
    assert bpy.data.actions["TgtOld"].use_fake_user


def test_esc_cancels_and_changes_nothing(scene, installed_extension):
    import bpy

    retarget = _ext(installed_extension, "blender.operators.retarget")
    src, tgt = _pair()
    _frame_by_frame(src)  # Esc in the middle of reading
    _choose(src, tgt)
    before = _snapshot()
    op, reports = _op()
    retarget.start_modal(op, bpy.context)
    job = op._r2et_run.job
    progress = _ext(installed_extension, "blender.progress")
    progress.STEP_BUDGET_S, budget = 0.0, progress.STEP_BUDGET_S  # one step per timer event
    try:
        while not (job.progress.stage == "read" and job.progress.done >= 200):
            assert retarget.modal_step(op, bpy.context, TIMER) == {"RUNNING_MODAL"}
    finally:
        progress.STEP_BUDGET_S = budget
    assert "Reading the action: 200 of 450 frames" in op._r2et_run.ui.line
    esc_release = types.SimpleNamespace(type="ESC", value="RELEASE")
    assert retarget.modal_step(op, bpy.context, esc_release) == {"RUNNING_MODAL"}
    assert retarget.modal_step(op, bpy.context, types.SimpleNamespace(type="ESC", value="PRESS")) == {"CANCELLED"}
    assert job.state == "CANCELLED" and op._r2et_run.ui.timer is None
    assert reports == [({"WARNING"}, "Retarget cancelled; nothing was changed")]
    _assert_unchanged(before)
    assert tgt.animation_data.action.name == "TgtOld"
    assert "Walk → Tgt" not in bpy.data.actions


def test_blender_cancelling_the_operator_changes_nothing(scene, installed_extension):
    """``cancel`` (Blender ends a running modal operator: file loaded, window closed)."""
    import bpy

    retarget = _ext(installed_extension, "blender.operators.retarget")
    src, tgt = _pair()
    _choose(src, tgt)
    before = _snapshot()
    op, _reports = _op()
    retarget.start_modal(op, bpy.context)
    retarget.modal_step(op, bpy.context, TIMER)
    retarget.stop_modal(op)
    assert op._r2et_run.job.state == "CANCELLED" and op._r2et_run.ui.timer is None
    _assert_unchanged(before)


def test_invoke_without_an_event_loop_runs_at_once(scene):
    """``bpy.ops.r2et.retarget('INVOKE_DEFAULT')`` in the bpy module (background): no event
    loop could drive a modal run, so invoke runs execute."""
    import bpy

    src, tgt = _pair()
    _choose(src, tgt)
    assert bpy.app.background
    assert bpy.ops.r2et.retarget("INVOKE_DEFAULT") == {"FINISHED"}
    assert tgt.animation_data.action.name == "Walk → Tgt"


# --- the batch operator, modal -----------------------------------------------------------------------


def _batch_pair():
    """Source with three actions (Walk assigned), target with its own action."""
    import bpy

    src, tgt = _pair()
    walk = src.animation_data.action
    for name, frames in (("Wave", (1, 300)), ("Jump", (1, 250))):
        src.animation_data.action = None
        _animate(src, frames=frames).name = name
    src.animation_data.action = walk
    bpy.context.scene.frame_set(7)
    return src, tgt


def test_batch_modal_finishes_like_execute(scene, installed_extension):
    import bpy

    batch = _ext(installed_extension, "blender.operators.retarget_batch")
    src, tgt = _batch_pair()
    _choose(src, tgt)
    op, reports = _op(actions="Walk,Wave,Jump", scope="OBJECT")
    batch.start_modal(op, bpy.context)
    lines = set()
    for _ in range(10_000):
        result = batch.modal_step(op, bpy.context, TIMER)
        lines.add(op._r2et_run.ui.line)
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"FINISHED"}, reports
    assert any("action 2 of 3 'Wave'" in line for line in lines), sorted(lines)[:5]
    assert reports[-1][0] == {"INFO"} and "3 of 3" in reports[-1][1]
    modal = {n: bpy.data.actions[n] for n in ("Walk → Tgt", "Wave → Tgt", "Jump → Tgt")}
    assert tgt.animation_data.action == modal["Jump → Tgt"] and src.animation_data.action.name == "Walk"
    for a in modal.values():
        a.name = "modal " + a.name
    assert bpy.ops.r2et.retarget_batch(actions="Walk,Wave,Jump") == {"FINISHED"}
    for name, a in modal.items():
        assert _same_keys(a, bpy.data.actions[name.replace("modal ", "")]), name


def test_batch_esc_takes_back_what_it_wrote(scene, installed_extension):
    """Esc while the second action is read: the first result is removed again, the target
    plays its own action (fake user as it was), the source plays Walk: the scene is as it was."""
    import bpy

    batch = _ext(installed_extension, "blender.operators.retarget_batch")
    src, tgt = _batch_pair()
    _choose(src, tgt)
    before = _snapshot()
    op, reports = _op(actions="Walk,Wave,Jump", scope="OBJECT")
    batch.start_modal(op, bpy.context)
    job = op._r2et_run.job
    # One step at a time: a timer event advances for a time budget and may step past this state.
    while not (job.progress.item == 1 and job.progress.stage == "read" and job.progress.done >= 200):
        assert job.step() == "RUNNING"
    assert "Walk → Tgt" in bpy.data.actions  # the first action was written
    assert batch.modal_step(op, bpy.context, types.SimpleNamespace(type="ESC", value="PRESS")) == {"CANCELLED"}
    assert reports == [({"WARNING"}, "Retarget cancelled; nothing was changed")]
    _assert_unchanged(before, "after Esc in a batch")
    assert "Walk → Tgt" not in bpy.data.actions and not bpy.data.actions["TgtOld"].use_fake_user


def test_batch_cancel_at_every_step_changes_nothing(scene, installed_extension):
    import bpy

    batch = _ext(installed_extension, "blender.operators.retarget_batch")
    progress = _ext(installed_extension, "blender.progress")
    src, tgt = _batch_pair()
    chosen = [bpy.data.actions[n] for n in ("Walk", "Jump")]
    kwargs = {"method": "copy", "readout": False}
    full = progress.Job(batch.batch_steps(src, tgt, chosen, kwargs))
    steps = 0
    while full.step() == "RUNNING":
        steps += 1
    assert full.state == "FINISHED" and len(full.report[0]) == 2
    for name in ("Walk → Tgt", "Jump → Tgt"):
        bpy.data.actions.remove(bpy.data.actions[name])
    tgt.animation_data.action = bpy.data.actions["TgtOld"]
    bpy.data.actions["TgtOld"].use_fake_user = False
    before = _snapshot()
    for k in range(0, steps + 1, 2):
        job = progress.Job(batch.batch_steps(src, tgt, chosen, kwargs))
        for _ in range(k):
            assert job.step() == "RUNNING"
        job.cancel()
        _assert_unchanged(before, f"batch cancelled after {k} of {steps} steps")


# --- one undo step per run ---------------------------------------------------------------------------


def test_one_undo_step_per_run(scene, installed_extension):
    """``bl_options`` {'REGISTER', 'UNDO'}: Blender pushes one undo step when the run finishes
    (also the modal run: its handler returns FINISHED once, after the keys are written). In the
    bpy module undo works once a first step is pushed; one ``ed.undo`` restores the scene as it
    was before the run, ``ed.redo`` brings the result back."""
    import bpy

    retarget = _ext(installed_extension, "blender.operators.retarget")
    assert retarget.R2ET_OT_retarget.bl_options == {"REGISTER", "UNDO"}
    src, tgt = _pair()
    _choose(src, tgt)
    bpy.ops.ed.undo_push(message="before retarget")
    before = _snapshot()
    # undo=True: push the operator's undo step as a call from the UI does (a plain script call doesn't)
    assert bpy.ops.r2et.retarget("EXEC_DEFAULT", True) == {"FINISHED"}
    after = _snapshot()
    assert after != before and "Walk → Tgt" in bpy.data.actions
    assert bpy.ops.ed.undo() == {"FINISHED"}
    _assert_unchanged(before, "after one undo")  # one step back: the whole run, and only it
    assert bpy.data.objects["Tgt"].animation_data.action.name == "TgtOld"
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert _snapshot() == after
