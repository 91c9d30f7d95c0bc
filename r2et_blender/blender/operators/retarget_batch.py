"""``r2et.retarget_batch``: retarget several actions of the source armature onto the target in
one run (one undo step). Each becomes a new action "SOURCE_ACTION → TARGET"; the source's own
action and slot are restored afterwards. A failing action is reported and skipped; when every
action fails the run is cancelled and the scene is left as it was.

From the UI (``invoke``) it runs as a modal operator like ``r2et.retarget`` (progress bar, status
line "action 2 of 5 ..."); Esc cancels and also removes the actions this run already wrote, so
the scene is left as it was. ``execute`` runs the same steps at once."""
from __future__ import annotations

import bpy
import numpy as np

from ...core.errors import R2ETError
from .. import pipeline
from .. import progress as progress_mod
from .retarget import SourceTargetProps, _arguments, invoke_modal, modal_step, stop_modal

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


_POSE_CHANNELS = (("location", 3), ("rotation_quaternion", 4), ("rotation_euler", 3),
                  ("rotation_axis_angle", 4), ("scale", 3))


def _pose_basis(obj) -> dict:
    """The armature's pose channels (what an action it plays overwrites), to put back."""
    n = len(obj.pose.bones)
    out = {}
    for name, size in _POSE_CHANNELS:
        buf = np.empty(n * size, dtype=np.float32)
        obj.pose.bones.foreach_get(name, buf)
        out[name] = buf
    return out


def _set_pose_basis(obj, basis: dict) -> None:
    for name, buf in basis.items():
        obj.pose.bones.foreach_set(name, buf)


def _one_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def batch_steps(source, target, chosen: list, kwargs: dict, *, threaded: bool = False):
    """The batch as a generator of :class:`.progress.Progress` (one :func:`.pipeline.retarget_steps`
    per action, ``item`` = its index); returns ``(reports, failed)``. The source's action and
    slot are restored at the end; closing it early (cancel) also removes the actions it wrote
    and gives the target back its action, slot and fake-user flag, so the scene is as it was."""
    had_data = source.animation_data is not None
    ad = source.animation_data if had_data else source.animation_data_create()
    saved_action, saved_slot = ad.action, ad.action_slot
    tad = target.animation_data
    t_action = tad.action if tad is not None else None
    t_slot = tad.action_slot if t_action is not None else None
    t_fake = t_action.use_fake_user if t_action is not None else False
    t_had_data = tad is not None
    t_pose = _pose_basis(target)  # the results played on it overwrite the pose of its unkeyed bones
    reports, failed, complete = [], [], False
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
                steps = pipeline.retarget_steps(source, target, threaded=threaded, **kwargs)
                try:
                    while True:
                        try:
                            step = next(steps)
                        except StopIteration as done:
                            reports.append(done.value)
                            break
                        yield step.of_item(i, len(chosen), name)
                finally:
                    steps.close()
            except Exception as exc:  # noqa: BLE001  (one broken action never stops the others)
                failed.append(f"{name} ({_one_line(exc)})")
            yield progress_mod.Progress("write", 1, 1, i, len(chosen), name)
        complete = True
    finally:
        ad.action = saved_action
        if saved_action is not None and saved_slot is not None:
            ad.action_slot = saved_slot
        if not complete:  # cancelled: take back what this run wrote
            for report in reports:
                written = bpy.data.actions.get(report.action)
                if written is not None:
                    bpy.data.actions.remove(written)
            tad = target.animation_data
            if tad is not None:
                tad.action = t_action
                if t_action is not None and t_slot is not None:
                    tad.action_slot = t_slot
                if not t_had_data:
                    target.animation_data_clear()
            if t_action is not None:
                t_action.use_fake_user = t_fake
            _set_pose_basis(target, t_pose)
            if not had_data and source.animation_data is not None and source.animation_data.action is None:
                source.animation_data_clear()
    return reports, failed


def _summary(source, target, chosen, reports) -> str:
    return (f"{reports[0].method}: {len(reports)} of {len(chosen)} actions of '{source.name}' "
            f"onto '{target.name}': " + ", ".join(f"'{r.action}'" for r in reports))


def _finish(op, context, value, source, target, chosen) -> set:
    """Report a finished batch; {'CANCELLED'} when every action failed (nothing was written)."""
    reports, failed = value
    settings = context.scene.r2et
    if not reports:
        op.report({"ERROR"}, f"No action could be retargeted: {'; '.join(failed)}")
        return {"CANCELLED"}
    settings.last_report = _summary(source, target, chosen, reports)
    settings.last_readout = "\n".join(f"{r.action.split(' → ')[0]}: {r.readout_line}"
                                      for r in reports if r.readout_line)
    if failed:
        op.report({"WARNING"}, f"{len(failed)} of {len(chosen)} actions failed: {'; '.join(failed)}")
    op.report({"INFO"}, settings.last_report)
    return {"FINISHED"}


def _setup(op, context):
    source, target, kwargs = _arguments(op, context)
    chosen = choose_actions(source, target, op.actions, op.scope)
    return source, target, chosen, kwargs


def start_modal(op, context) -> None:
    """Set ``op`` up for :func:`.retarget.modal_step` (``op._r2et_run``). Raises R2ETError."""
    source, target, chosen, kwargs = _setup(op, context)
    job = progress_mod.Job(batch_steps(source, target, chosen, kwargs, threaded=True))
    op._r2et_run = progress_mod.ModalRun(
        context, job, f"R²ET: {len(chosen)} actions of '{source.name}' → '{target.name}'",
        lambda op_, ctx, value: _finish(op_, ctx, value, source, target, chosen))


class R2ET_OT_retarget_batch(SourceTargetProps, bpy.types.Operator):
    """Retarget several actions of the source armature onto the target (one new action each; Esc cancels)"""

    bl_idname = "r2et.retarget_batch"
    bl_label = "Retarget Actions"
    bl_options = {"REGISTER", "UNDO"}
    actions: bpy.props.StringProperty(name="Actions", default="", options={"SKIP_SAVE"},
                                      description="Comma-separated action names (overrides the scope)")
    scope: bpy.props.EnumProperty(name="Actions", items=SCOPES, default="OBJECT",
                                  description="Which actions to retarget when no names are given")

    def execute(self, context):
        try:
            source, target, chosen, kwargs = _setup(self, context)
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm = getattr(context, "window_manager", None)
        bar = wm is not None and getattr(context, "window", None) is not None and not bpy.app.background
        if bar:
            wm.progress_begin(0, 100)
        try:
            value = progress_mod.drive(
                batch_steps(source, target, chosen, kwargs),
                (lambda p: wm.progress_update(int(100 * p.fraction))) if bar else None)
        finally:
            if bar:
                wm.progress_end()
        return _finish(self, context, value, source, target, chosen)

    def invoke(self, context, _event):
        return invoke_modal(self, context, start_modal)

    def modal(self, context, event):
        return modal_step(self, context, event)

    def cancel(self, _context):
        stop_modal(self)
