"""The R²ET tab of the 3D Viewport sidebar (N panel)."""
from __future__ import annotations

import bpy

from ...core.errors import R2ETError
from .. import balance
from ..operators.retarget import ready


class R2ET_PT_retarget(bpy.types.Panel):
    bl_label = "R²ET Retargeting"
    bl_idname = "R2ET_PT_retarget"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "R²ET"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.r2et
        col = layout.column(align=True)
        col.prop(settings, "source")
        col.prop(settings, "target")
        layout.prop(settings, "method")
        layout.prop(settings, "copy_extras")
        layout.prop(settings, "show_readout")
        row = layout.row()
        row.scale_y = 1.4
        row.enabled = ready(context)  # the panel's choice, or else the selection
        row.operator("r2et.retarget", icon="ARMATURE_DATA")
        row = layout.row()
        row.enabled = ready(context)
        row.operator("r2et.retarget_batch", text="Retarget Every Action", icon="ACTION")
        if settings.last_report:
            box = layout.box()
            for line in settings.last_report.split("; "):
                box.label(text=line)
        if settings.last_readout and settings.last_readout not in settings.last_report:  # batch runs
            box = layout.box()
            box.label(text="Copy → result", icon="INFO")
            for line in settings.last_readout.split("\n"):
                box.label(text=line)


class R2ET_UL_mapping(bpy.types.UIList):
    """One row per canonical joint: the joint, and the armature's bone mapped to it."""

    bl_idname = "R2ET_UL_mapping"

    def draw_item(self, _context, layout, data, item, _icon, _active_data, _active_propname, _index=0, _flt_flag=0):
        # ``data`` is the armature object holding the list.
        row = layout.row(align=True)
        split = row.split(factor=0.42, align=True)
        split.label(text=item.joint, icon="BONE_DATA" if item.bone else "BLANK1")
        if data.type == "ARMATURE" and data.data is not None:
            split.prop_search(item, "bone", data.data, "bones", text="")
        else:
            split.prop(item, "bone", text="")

    def filter_items(self, _context, data, propname):
        items = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(items)
        if self.filter_name:
            needle = self.filter_name.lower()
            flags = [self.bitflag_filter_item if needle in (it.joint + " " + it.bone).lower() else 0
                     for it in items]
        return flags, []


class R2ET_PT_mapping(bpy.types.Panel):
    """The detected bone mapping of the source and target, editable, with JSON presets."""

    bl_label = "Bone Mapping"
    bl_idname = "R2ET_PT_mapping"
    bl_parent_id = "R2ET_PT_retarget"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "R²ET"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.r2et
        for role, obj in (("SOURCE", settings.source), ("TARGET", settings.target)):
            box = layout.box()
            title = "Source" if role == "SOURCE" else "Target"
            if obj is None:
                box.label(text=f"{title}: choose an armature above", icon="INFO")
                continue
            box.label(text=f"{title}: {obj.name}", icon="ARMATURE_DATA")
            box.prop(obj, "r2et_mapping_override")
            if len(obj.r2et_mapping):
                box.template_list("R2ET_UL_mapping", role.lower(), obj, "r2et_mapping",
                                  obj, "r2et_mapping_index", rows=6)
            row = box.row(align=True)
            op = row.operator("r2et.mapping_detect", icon="VIEWZOOM")
            op.role = role
            op = row.operator("r2et.mapping_load", text="Load", icon="FILE_FOLDER")
            op.role = role
            sub = row.row(align=True)
            sub.enabled = len(obj.r2et_mapping) > 0
            op = sub.operator("r2et.mapping_save", text="Save", icon="FILE_TICK")
            op.role = role


class R2ET_PT_balance(bpy.types.Panel):
    """Balance of the target's R²ET result (paper Fig. 8): from the semantics-preserving pose
    (weight 0) to the penetration-free one (weight 1), per limb joint; re-blends without running
    the networks."""

    bl_label = "Balance"
    bl_idname = "R2ET_PT_balance"
    bl_parent_id = "R2ET_PT_retarget"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "R²ET"

    def draw(self, context):
        layout = self.layout
        try:
            obj = balance.target_for(context)
        except R2ETError as exc:
            layout.label(text=str(exc), icon="INFO")
            return
        ok, message = balance.panel_state(obj)
        settings = balance.settings_of(obj)
        if not ok or settings is None:
            layout.label(text=message, icon="INFO")
            return
        layout.label(text=message, icon="ACTION")
        layout.prop(settings, "strength", slider=True)
        row = layout.row(align=True)
        row.operator("r2et.balance", text="Semantics Only").preset = "semantics"
        row.operator("r2et.balance", text="Shape Only").preset = "shape"
        row = layout.row(align=True)
        row.operator("r2et.balance", text="Reset to Learned", icon="LOOP_BACK").preset = "learned"
        row.operator("r2et.balance", text="Re-blend", icon="FILE_REFRESH").preset = "current"
        for limb, joints in balance.PANEL_LIMBS:
            box = layout.box()
            box.label(text=limb)
            col = box.column(align=True)
            for joint, label in joints:
                js = getattr(settings, joint)
                row = col.row(align=True)
                split = row.split(factor=0.3, align=True)
                split.label(text=label)
                split.prop(js, "mode", text="")
                split.prop(js, "weight" if js.mode == "fixed" else "gain", slider=True)
        animated = balance.animated_paths(obj)
        if animated:
            layout.label(text=f"{len(animated)} animated setting(s): after editing their keys press Re-blend",
                         icon="KEYINGSET")
        if settings.status:
            layout.label(text=settings.status, icon="ERROR")
