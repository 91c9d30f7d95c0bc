"""``r2et.retarget_batch``: retarget several actions of the source armature onto the target in
one run (one undo step). Each becomes a new action "SOURCE_ACTION → TARGET"; the source's own
action and slot are restored afterwards. A failing action is reported and skipped; when every
action fails the run is cancelled and the scene is left as it was."""
from __future__ import annotations

import bpy

from ...core.errors import R2ETError
from .. import mapping_edit, pipeline, preferences
from .retarget import SourceTargetProps, _resolve

SCOPES = (
    ("OBJECT", "Actions of the Source", "Every action with a slot for the source armature"),
    ("ALL", "All Actions", "Every action of the file (except those of the target and earlier results)"),
)


def _has_keys(action) -> bool:
    for layer in action.layers:
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                if any(len(fc.keyframe_points) for fc in bag.fcurves):
                    return True
    return False


def _slot_for(action, obj):
    """The action's slot for ``obj``: the one it uses or is named for, else the only object slot."""
    slots = [s for s in action.slots if s.target_id_type in ("OBJECT", "UNSPECIFIED")]
    for s in slots:
        if s.identifier == "OB" + obj.name or obj in s.users():
            return s
    return slots[0] if len(slots) == 1 else None


def _uses(action, obj) -> bool:
    ad = obj.animation_data
    return (ad is not None and ad.action == action) or any(obj in s.users() for s in action.slots)


def choose_actions(source, target, names: str = "", scope: str = "OBJECT") -> list:
    """The actions to retarget: ``names`` (comma-separated) if given, else by ``scope``.
    Raises R2ETError for an unknown name or an empty choice."""
    if names.strip():
        if names in bpy.data.actions:
            return [bpy.data.actions[names]]
        chosen = []
        for n in (p.strip() for p in names.split(",")):
            if not n:
                continue
            if n not in bpy.data.actions:
                raise R2ETError(f"No action named '{n}'")
            chosen.append(bpy.data.actions[n])
        return chosen
    current = source.animation_data.action if source.animation_data else None
    if scope == "ALL":
        chosen = [a for a in bpy.data.actions
                  if a == current or (" → " not in a.name and not _uses(a, target))]
    else:
        chosen = [a for a in bpy.data.actions if a == current or (
            any(s.identifier == "OB" + source.name or source in s.users() for s in a.slots))]
    if not chosen:
        raise R2ETError(f"The source '{source.name}' has no action to retarget")
    return chosen


class R2ET_OT_retarget_batch(SourceTargetProps, bpy.types.Operator):
    """Retarget several actions of the source armature onto the target (one new action each)"""

    bl_idname = "r2et.retarget_batch"
    bl_label = "Retarget Actions"
    bl_options = {"REGISTER", "UNDO"}
    actions: bpy.props.StringProperty(name="Actions", default="", options={"SKIP_SAVE"},
                                      description="Comma-separated action names (overrides the scope)")
    scope: bpy.props.EnumProperty(name="Actions", items=SCOPES, default="OBJECT",
                                  description="Which actions to retarget when no names are given")

    def execute(self, context):
        settings = context.scene.r2et
        try:
            source, target = _resolve(context, self)
            preferences.apply(context)
            chosen = choose_actions(source, target, self.actions, self.scope)
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        ad = source.animation_data
        if ad is None:
            ad = source.animation_data_create()
        saved_action, saved_slot = ad.action, ad.action_slot
        wm = getattr(context, "window_manager", None)
        progress = wm is not None and getattr(context, "window", None) is not None
        if progress:
            wm.progress_begin(0, len(chosen))
        reports, failed = [], []
        try:
            for i, action in enumerate(chosen):
                name = action.name
                try:
                    if not _has_keys(action):
                        raise R2ETError("it has no keyframes")
                    ad.action = action
                    slot = _slot_for(action, source)
                    if ad.action_slot is None and slot is not None:
                        ad.action_slot = slot
                    if ad.action_slot is None:
                        raise R2ETError("it has no slot for the source")
                    reports.append(pipeline.retarget_objects(
                        source, target, method=self.method or settings.method,
                        copy_extras=settings.copy_extras, source_mapping=mapping_edit.override(source),
                        target_mapping=mapping_edit.override(target), readout=settings.show_readout))
                except Exception as exc:  # noqa: BLE001  (one broken action never stops the others)
                    failed.append(f"{name} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})")
                if progress:
                    wm.progress_update(i + 1)
        finally:
            ad.action = saved_action
            if saved_action is not None and saved_slot is not None:
                ad.action_slot = saved_slot
            if progress:
                wm.progress_end()
        if not reports:
            self.report({"ERROR"}, f"No action could be retargeted: {'; '.join(failed)}")
            return {"CANCELLED"}
        settings.last_report = (f"{reports[0].method}: {len(reports)} of {len(chosen)} actions of '{source.name}' "
                                f"onto '{target.name}': " + ", ".join(f"'{r.action}'" for r in reports))
        settings.last_readout = "\n".join(f"{r.action.split(' → ')[0]}: {r.readout_line}" for r in reports if r.readout_line)
        if failed:
            self.report({"WARNING"}, f"{len(failed)} of {len(chosen)} actions failed: {'; '.join(failed)}")
        self.report({"INFO"}, settings.last_report)
        return {"FINISHED"}
