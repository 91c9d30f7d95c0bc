"""``r2et.retarget``: retarget the source armature's action onto the target armature.

An armature whose "Use Edited Mapping" is on (``Object.r2et_mapping_override``) is read with its
edited bone mapping (the Bone Mapping panel) instead of the automatic detection.

From the UI (``invoke``) it runs as a modal operator on a window timer: a progress bar and a
status bar line while it reads the action, infers and writes the keys; Esc cancels and leaves the
scene as it was. ``execute`` (scripts, ``blender -b``, the bpy module) runs the same steps at once.
One run is one undo step."""
from __future__ import annotations

import traceback

import bpy

from ...core.errors import R2ETError
from .. import mapping_edit, pipeline, preferences
from .. import progress as progress_mod


def _resolve(context, op) -> tuple:
    """Source and target: operator arguments, else the panel's choice, else the selection
    (active armature = target, the other selected armature = source)."""
    settings = context.scene.r2et
    objects = bpy.data.objects
    source = objects.get(op.source) if op.source else settings.source
    target = objects.get(op.target) if op.target else settings.target
    if op.source and source is None:
        raise R2ETError(f"No object named '{op.source}'")
    if op.target and target is None:
        raise R2ETError(f"No object named '{op.target}'")
    active = context.view_layer.objects.active
    selected = [ob for ob in context.selected_objects if ob.type == "ARMATURE"]
    if target is None and active is not None and active.type == "ARMATURE" and active != source:
        target = active
    if source is None:
        others = [ob for ob in selected if ob != target]
        if len(others) == 1:
            source = others[0]
    if source is None or target is None:
        raise R2ETError("Choose a source and a target armature in the R²ET panel (or select the source, then the target)")
    if source == target:
        raise R2ETError(f"The source and the target are the same object '{source.name}'; choose two different armatures")
    return source, target


def ready(context) -> bool:
    """Whether the operator, run without arguments, finds a source and a target (the panel's
    choice or the selection); used to enable the panel's button."""
    try:
        _resolve(context, _NO_ARGS)
    except R2ETError:
        return False
    return True


class _NoArgs:
    source = target = ""


_NO_ARGS = _NoArgs()


class SourceTargetProps:
    """Operator arguments shared by the retarget operators (empty = the panel's choice)."""

    source: bpy.props.StringProperty(name="Source", default="", options={"SKIP_SAVE"},
                                     description="Source armature name (default: the panel's choice)")
    target: bpy.props.StringProperty(name="Target", default="", options={"SKIP_SAVE"},
                                     description="Target armature name (default: the panel's choice)")
    method: bpy.props.StringProperty(name="Method", default="", options={"SKIP_SAVE"},
                                     description="Method name (default: the panel's choice)")


def _arguments(op, context) -> tuple:
    """(source, target, keyword arguments of :func:`.pipeline.retarget_steps`) for a run of
    ``op`` (also the batch operator's); applies the add-on preferences. Raises R2ETError."""
    settings = context.scene.r2et
    source, target = _resolve(context, op)
    preferences.apply(context)  # backend, model file, threads of the add-on preferences
    return source, target, {
        "method": op.method or settings.method, "copy_extras": settings.copy_extras,
        "source_mapping": mapping_edit.override(source), "target_mapping": mapping_edit.override(target),
        "readout": settings.show_readout,
    }


def _finished(op, context, report) -> None:
    settings = context.scene.r2et
    settings.last_report = report.summary()
    settings.last_readout = report.readout_line
    op.report({"INFO"}, report.summary())


def _finish(op, context, report) -> set:
    _finished(op, context, report)
    return {"FINISHED"}


def start_modal(op, context) -> None:
    """Set ``op`` up for :func:`modal_step`: ``op._r2et_run``, a :class:`.progress.ModalRun` of
    a :class:`.pipeline.RetargetJob` whose method runs in a worker thread. Raises R2ETError."""
    source, target, kwargs = _arguments(op, context)
    job = pipeline.RetargetJob(source, target, threaded=True, **kwargs)
    op._r2et_run = progress_mod.ModalRun(context, job, f"R²ET: '{source.name}' → '{target.name}'", _finish)


def modal_step(op, context, event) -> set:
    """The modal handler of a run set up by a ``start_modal`` (also the batch operator's)."""
    return op._r2et_run.handle(op, context, event)


def stop_modal(op) -> None:
    """Blender cancels the operator (window closed, file loaded): stop, change nothing."""
    run = getattr(op, "_r2et_run", None)
    if run is not None:
        run.stop()


def invoke_modal(op, context, start) -> set:
    """``invoke`` of the retarget operators: a modal run (``start(op, context)`` sets it up)
    where an event loop can drive it, else ``execute`` at once (background, the bpy module)."""
    if bpy.app.background or context.window is None:
        return op.execute(context)
    try:
        start(op, context)
    except R2ETError as exc:
        op.report({"ERROR"}, str(exc))
        return {"CANCELLED"}
    context.window_manager.modal_handler_add(op)
    return {"RUNNING_MODAL"}


class R2ET_OT_retarget(SourceTargetProps, bpy.types.Operator):
    """Retarget the source armature's action onto the target armature (Esc cancels)"""

    bl_idname = "r2et.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            source, target, kwargs = _arguments(self, context)
            report = pipeline.retarget_objects(source, target, **kwargs)
        except Exception as exc:  # noqa: BLE001  (one line for the user; nothing was written)
            if not isinstance(exc, R2ETError):
                traceback.print_exc()  # the console keeps the details of an unforeseen failure
            self.report({"ERROR"}, progress_mod.one_line(exc))
            return {"CANCELLED"}
        _finished(self, context, report)
        return {"FINISHED"}

    def invoke(self, context, _event):
        return invoke_modal(self, context, start_modal)

    def modal(self, context, event):
        return modal_step(self, context, event)

    def cancel(self, _context):
        stop_modal(self)
