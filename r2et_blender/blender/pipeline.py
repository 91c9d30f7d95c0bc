"""The one path: scene → scene reader → Motion, Character → method → result → key writer → scene.

Used by the operator, the command line and (later) training and the benchmark.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import bpy

from ..core import methods as methods_mod
from ..core import readout as readout_mod
from ..core.errors import R2ETError, RigError
from ..core.mapping import BoneMapping, validate_mapping
from . import key_writer, scene_reader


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
                     readout: bool = False) -> RetargetReport:
    """Retarget the source armature's action onto the target armature (writes a new action).

    ``source_mapping`` / ``target_mapping`` replace the automatic bone detection (e.g. a mapping
    saved with :meth:`BoneMapping.save` and edited by the user). Nothing in the scene changes
    unless the whole run succeeds.

    ``readout``: also measure penetration % and hand contact of Copy vs the result on the
    target's mesh (:func:`..core.readout.clip_readout`), in ``info["readout"]`` (None without a
    mesh) and as a line of :meth:`RetargetReport.summary`.
    """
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
    motion, source_rig = scene_reader.read_motion(source_obj, fps=fps, extras=copy_extras, mapping=source_mapping)
    if scene_reader.skinned_meshes(source_obj) and source_rig.reference == "rest":
        try:  # the performer's body, when it has one (R²ET reads its shape)
            motion.source = scene_reader.read_character(source_obj, rig=source_rig)
        except R2ETError:
            motion.source = None
    character = scene_reader.read_character(target_obj, meshes=meshes, mapping=target_mapping)
    result = method_obj.retarget(motion, character)
    if not copy_extras:
        result.extra_rotations = {}
    extra = {}
    if readout:
        try:  # a quality readout never costs the user the retarget itself
            extra["readout"] = readout_mod.clip_readout(motion, character, result)
        except Exception as exc:  # noqa: BLE001
            extra["readout_error"] = f"no readout ({type(exc).__name__}: {exc})".splitlines()[0]
    scene = bpy.context.scene
    scene_fps = scene.render.fps / scene.render.fps_base
    written = key_writer.write_result(
        target_obj, character.rig, result, action_name=action_name or action_name_for(source_obj, target_obj),
        frame_start=motion.frame_start, scene_fps=scene_fps,
    )
    return RetargetReport(
        source=source_obj.name, target=target_obj.name, method=method_obj.name, action=written.action.name,
        previous_action=written.previous_action.name if written.previous_action else None,
        frames=written.frames, fps=result.fps, source_preset=source_rig.preset,
        target_preset=character.rig.preset, keys=written.keys, seconds=time.perf_counter() - t0,
        info={"note": note, **{k: v for k, v in result.info.items() if k == "root_scale"}, **extra},
    )
