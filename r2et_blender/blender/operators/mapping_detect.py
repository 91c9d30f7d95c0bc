"""``r2et.mapping_detect``: fill an armature's bone mapping list from the automatic detection."""
from __future__ import annotations

import bpy

from ...core.errors import R2ETError
from .. import mapping_edit

ROLE_ITEMS = [("SOURCE", "Source", "The panel's source armature"),
              ("TARGET", "Target", "The panel's target armature")]


class R2ET_OT_mapping_detect(bpy.types.Operator):
    """Fill the bone mapping list with the automatically detected mapping"""

    bl_idname = "r2et.mapping_detect"
    bl_label = "Detect"
    bl_options = {"REGISTER", "UNDO"}

    role: bpy.props.EnumProperty(name="Armature", items=ROLE_ITEMS, default="TARGET",
                                 description="Which of the panel's armatures")
    armature: bpy.props.StringProperty(name="Armature Name", default="", options={"SKIP_SAVE"},
                                     description="Armature name (default: the panel's source or target)")

    def execute(self, context):
        try:
            obj = mapping_edit.armature_for(context, self.role, self.armature)
            mapping = mapping_edit.detect(obj)
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        mapping_edit.fill(obj, mapping)
        obj.r2et_mapping_override = True
        where = f" (preset {mapping.preset})" if mapping.preset else ""
        why = mapping_edit.problem(obj, mapping)
        if why:
            self.report({"WARNING"}, f"'{obj.name}': {len(mapping.joints)} of 22 joints detected{where}; {why}")
        else:
            self.report({"INFO"}, f"'{obj.name}': {len(mapping.joints)} of 22 joints detected{where}")
        return {"FINISHED"}
