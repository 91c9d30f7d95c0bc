"""``r2et.mapping_load``: read a bone mapping JSON file into an armature's mapping list."""
from __future__ import annotations

import bpy

from ...core.errors import R2ETError
from ...core.mapping import BoneMapping
from .. import mapping_edit
from .mapping_detect import ROLE_ITEMS


class R2ET_OT_mapping_load(bpy.types.Operator):
    """Load a bone mapping JSON preset into the list (and use it for retargeting)"""

    bl_idname = "r2et.mapping_load"
    bl_label = "Load Mapping"
    bl_options = {"REGISTER", "UNDO"}

    filepath: bpy.props.StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"},
                                       description="JSON file to read")
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})
    role: bpy.props.EnumProperty(name="Armature", items=ROLE_ITEMS, default="TARGET",
                                 description="Which of the panel's armatures")
    armature: bpy.props.StringProperty(name="Armature Name", default="", options={"SKIP_SAVE"},
                                     description="Armature name (default: the panel's source or target)")

    def invoke(self, context, _event):
        try:
            mapping_edit.armature_for(context, self.role, self.armature)
            folder = mapping_edit.presets_dir()
        except (R2ETError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if not self.filepath:
            self.filepath = str(folder) + "/"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            obj = mapping_edit.armature_for(context, self.role, self.armature)
            if not self.filepath:
                raise R2ETError("No bone mapping file given to load")
            mapping = BoneMapping.load(bpy.path.abspath(self.filepath))
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        mapping_edit.fill(obj, mapping)
        obj.r2et_mapping_override = True
        why = mapping_edit.problem(obj, mapping)
        if why:
            self.report({"WARNING"}, f"Loaded into '{obj.name}', but it does not fit this rig: {why}")
        else:
            self.report({"INFO"}, f"Loaded the bone mapping ({len(mapping.joints)} joints) into '{obj.name}'")
        return {"FINISHED"}
