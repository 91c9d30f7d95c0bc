"""The R²ET tab of the 3D Viewport sidebar (N panel)."""
from __future__ import annotations

import bpy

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
        row = layout.row()
        row.scale_y = 1.4
        row.enabled = ready(context)  # the panel's choice, or else the selection
        row.operator("r2et.retarget", icon="ARMATURE_DATA")
        if settings.last_report:
            box = layout.box()
            for line in settings.last_report.split("; "):
                box.label(text=line)
