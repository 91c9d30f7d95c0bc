"""``r2et.retarget``: retarget the source armature's action onto the target armature.

An armature whose "Use Edited Mapping" is on (``Object.r2et_mapping_override``) is read with its
edited bone mapping (the Bone Mapping panel) instead of the automatic detection."""
from __future__ import annotations

import bpy

from ...core.errors import R2ETError
from .. import mapping_edit, pipeline, preferences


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


class R2ET_OT_retarget(SourceTargetProps, bpy.types.Operator):
    """Retarget the source armature's action onto the target armature"""

    bl_idname = "r2et.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        settings = context.scene.r2et
        try:
            source, target = _resolve(context, self)
            preferences.apply(context)  # backend, model file, threads of the add-on preferences
            report = pipeline.retarget_objects(source, target, method=self.method or settings.method,
                                               copy_extras=settings.copy_extras,
                                               source_mapping=mapping_edit.override(source),
                                               target_mapping=mapping_edit.override(target),
                                               readout=settings.show_readout)
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        settings.last_report = report.summary()
        settings.last_readout = report.readout_line
        self.report({"INFO"}, report.summary())
        return {"FINISHED"}
