"""The one path: scene → scene reader → Motion, Character → method → result → key writer → scene.

Used by the operator, the command line and (later) training and the benchmark.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import bpy

from ..core import contact_guard, contact_step, foot_plant, performer_body, push_out, residual_checks
from ..core import methods as methods_mod
from ..core import readout as readout_mod
from ..core.errors import R2ETError, RigError
from ..core.mapping import BoneMapping, validate_mapping
from ..r2et.variants import R2ET_VARIANTS
from . import key_writer, scene_reader
from . import balance
from . import progress as progress_mod
from .progress import Progress


@dataclass
class RetargetReport:
    source: str
    target: str
    method: str
    action: str
    previous_action: str | None
    frames: int
    fps: float
    source_preset: str | None
    target_preset: str | None
    keys: int
    seconds: float
    info: dict = field(default_factory=dict)

    @property
    def readout_line(self) -> str:
        """The readout (Copy → result) as one short line; empty when none was asked for."""
        if "readout" not in self.info:
            return self.info.get("readout_error", "")
        return readout_mod.format_readout(self.info["readout"])

    def summary(self) -> str:
        kept = f"; previous action '{self.previous_action}' kept" if self.previous_action else ""
        if self.info.get("note"):
            kept += f"; {self.info['note']}"
        if self.readout_line:
            kept += f"; {self.readout_line}"
        return (f"{self.method}: {self.frames} frames of '{self.source}' onto '{self.target}' as action "
                f"'{self.action}' ({self.keys} keys, {self.seconds:.2f} s{kept})")


def _check_editable(obj, role: str) -> None:
    if obj.library is not None or (obj.data is not None and obj.data.library is not None):
        raise RigError(f"The {role} '{obj.name}' is linked from a library; make it local or use a library override")


def action_name_for(source_obj, target_obj) -> str:
    src = source_obj.animation_data.action.name if source_obj.animation_data and source_obj.animation_data.action else source_obj.name
    return f"{src.split(' → ')[0]} → {target_obj.name}"


def retarget_objects(source_obj, target_obj, method: str = "auto", *, fps: float | None = None,
                     copy_extras: bool = True, action_name: str | None = None,
                     meshes: list | None = None,
                     source_mapping: BoneMapping | None = None,
                     target_mapping: BoneMapping | None = None,
                     readout: bool = False, progress=None) -> RetargetReport:
    """Retarget the source armature's action onto the target armature (writes a new action).

    ``source_mapping`` / ``target_mapping`` replace the automatic bone detection (e.g. a mapping
    saved with :meth:`BoneMapping.save` and edited by the user). Nothing in the scene changes
    unless the whole run succeeds.

    ``readout``: also measure penetration % and hand contact of Copy vs the result on the
    target's mesh (:func:`..core.readout.clip_readout`), in ``info["readout"]`` (None without a
    mesh) and as a line of :meth:`RetargetReport.summary`.

    ``progress``: called with a :class:`.progress.Progress` after each step (every
    ``scene_reader.READ_CHUNK`` frames read, the bodies, each chunk of frames R²ET infers, the
    readout, the keys); an exception it raises (e.g. :class:`.progress.Cancelled`) stops the run
    and nothing is written.
    """
    return progress_mod.drive(retarget_steps(
        source_obj, target_obj, method, fps=fps, copy_extras=copy_extras, action_name=action_name,
        meshes=meshes, source_mapping=source_mapping, target_mapping=target_mapping, readout=readout,
        progress=progress), progress)


def _infer(method_obj, motion, character, copy_extras: bool, report=None):
    """The method (bpy-free); ``report(done, total)`` per chunk of frames where it has chunks."""
    try:
        method_obj.progress = report  # read by r2et.inference (R²ET); other methods ignore it
    except AttributeError:
        pass
    result = method_obj.retarget(motion, character)
    if not copy_extras:
        result.extra_rotations = {}
    return result


def _readout(motion, character, result, _report=None) -> dict:
    """The quality readout (bpy-free) as ``info`` entries; never fails the run."""
    try:
        return {"readout": readout_mod.clip_readout(motion, character, result)}
    except Exception as exc:  # noqa: BLE001  (a quality readout never costs the user the retarget itself)
        return {"readout_error": f"no readout ({type(exc).__name__}: {exc})".splitlines()[0]}


def _no_body_note(method_obj, character, target_obj) -> str:
    """The report's explicit word when R²ET runs on a target without a body: its shape module,
    contact step and guard need the target's skinned mesh, so only the skeleton-aware part acts.
    Names a mesh that has the target's vertex groups but is not bound to it (no Armature
    modifier, no armature parent)."""
    if method_obj.name not in R2ET_VARIANTS or character.has_mesh:
        return ""
    bones = set(target_obj.data.bones.keys())
    unbound = [ob.name for ob in bpy.context.scene.objects if ob.type == "MESH"
               and not any(m.type == "ARMATURE" and m.object is not None for m in ob.modifiers)
               and any(g.name in bones for g in ob.vertex_groups)]
    why = (f"the mesh '{unbound[0]}' has its vertex groups but is not bound to it (add an Armature modifier)"
           if unbound else "it deforms no mesh")
    return (f"no body: {why}, so R²ET ran on the skeleton of '{target_obj.name}' only "
            "(no shape correction, contact step or guard)")


def retarget_steps(source_obj, target_obj, method: str = "auto", *, fps: float | None = None,
                   copy_extras: bool = True, action_name: str | None = None,
                   meshes: list | None = None,
                   source_mapping: BoneMapping | None = None,
                   target_mapping: BoneMapping | None = None,
                   readout: bool = False, progress=None, threaded: bool = False):
    """:func:`retarget_objects` as a generator: yields a :class:`.progress.Progress` per step and
    returns the :class:`RetargetReport` (the modal operator advances it on a timer). The keys are
    written in its last step, so closing it earlier leaves the scene as it was.

    ``threaded``: the method and the readout run in a worker thread (they never touch bpy) and
    their progress is yielded while they run; otherwise they run inline and report chunks to
    ``progress`` directly."""
    t0 = time.perf_counter()
    chosen, note = methods_mod.resolve_method(method)  # "auto": R²ET once weights exist, else Copy
    method_obj = methods_mod.get_method(chosen)
    scene_reader._check_armature(source_obj, "source")
    scene_reader._check_armature(target_obj, "target")
    _check_editable(target_obj, "target")
    if source_obj == target_obj:
        raise RigError(f"The source and the target are the same object '{source_obj.name}'; choose two different armatures")
    if source_mapping is not None:
        validate_mapping(source_mapping, scene_reader.bone_list(source_obj))
    if target_mapping is not None:
        validate_mapping(target_mapping, scene_reader.bone_list(target_obj))
    yield Progress("start")
    motion, source_rig = yield from progress_mod.stage("read", scene_reader.iter_read_motion(
        source_obj, fps=fps, extras=copy_extras, mapping=source_mapping))
    yield Progress("read", motion.num_frames, motion.num_frames)
    # The performer's body, when it has one: R²ET reads its shape and the readout its contacts;
    # Copy alone has no use for it (reading skin weights is most of reading a body).
    wants_bodies = readout or method_obj.name != "copy"
    if wants_bodies and scene_reader.skinned_meshes(source_obj) and source_rig.reference == "rest":
        try:
            motion.source = scene_reader.read_character(source_obj, rig=source_rig)
        except R2ETError:
            motion.source = None
    # The target's body likewise: Copy copies rotations onto the skeleton, so without the readout
    # it reads the target's skeleton only (its skin weights are most of the stage's time).
    target_meshes = meshes if wants_bodies else []
    character = scene_reader.read_character(target_obj, meshes=target_meshes, mapping=target_mapping)
    body_note = _no_body_note(method_obj, character, target_obj)
    yield Progress("bodies")
    t = motion.num_frames
    if threaded:  # the modal operator: inference in a worker thread, the UI stays responsive
        result = yield from progress_mod.in_worker(
            "infer", lambda report: _infer(method_obj, motion, character, copy_extras, report), t)
    else:
        chunk = None if progress is None else (lambda done, total: progress(Progress("infer", done, total)))
        result = _infer(method_obj, motion, character, copy_extras, chunk)
    yield Progress("infer", t, t)
    extra = {}
    if readout:
        if threaded:
            extra = yield from progress_mod.in_worker("readout", lambda report: _readout(
                motion, character, result, report), 1)
        else:
            extra = _readout(motion, character, result)
        yield Progress("readout")
    yield Progress("write", 0, 1)
    scene = bpy.context.scene
    scene_fps = scene.render.fps / scene.render.fps_base
    written = key_writer.write_result(
        target_obj, character.rig, result, action_name=action_name or action_name_for(source_obj, target_obj),
        frame_start=motion.frame_start, scene_fps=scene_fps,
    )
    # The balance sliders' cache (R²ET intermediates on the result action); never fails the run.
    info = result.info
    checks = residual_checks.summary(info.get("skeleton_scale"), info.get("copy_guard_scale"), info.get("planted"))
    note = "; ".join(n for n in (note, body_note, performer_body.summary(info.get("performer_body")), checks,
                                 foot_plant.summary(info.get("foot_plant")),
                                 contact_step.summary(result.info.get("contact_step")),
                                 push_out.summary(result.info.get("push_out")),
                                 contact_guard.summary(result.info.get("guard_scale")), balance.store_result(
        target_obj, written.action, character.rig, result, frame_start=motion.frame_start, scene_fps=scene_fps)) if n)
    return RetargetReport(
        source=source_obj.name, target=target_obj.name, method=method_obj.name, action=written.action.name,
        previous_action=written.previous_action.name if written.previous_action else None,
        frames=written.frames, fps=result.fps, source_preset=source_rig.preset,
        target_preset=character.rig.preset, keys=written.keys, seconds=time.perf_counter() - t0,
        info={"note": note, **{k: v for k, v in result.info.items() if k == "root_scale"}, **extra},
    )


class RetargetJob(progress_mod.Job):
    """One retarget (:func:`retarget_steps`, which gets the keyword arguments) as a
    :class:`.progress.Job`; ``report`` is the :class:`RetargetReport`. ``threaded``: the method
    runs in a worker thread (the modal operator)."""

    def __init__(self, source_obj, target_obj, *, threaded: bool = True, **kwargs):
        super().__init__(retarget_steps(source_obj, target_obj, threaded=threaded, **kwargs))
