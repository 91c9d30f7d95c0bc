"""``r2et.mapping_save``: write an armature's edited bone mapping to a JSON file."""
from __future__ import annotations

from pathlib import Path

import bpy

from ...core.errors import R2ETError
from .. import mapping_edit
from .mapping_detect import ROLE_ITEMS


class R2ET_OT_mapping_save(bpy.types.Operator):
    """Save the bone mapping list as a JSON preset"""

    bl_idname = "r2et.mapping_save"
    bl_label = "Save Mapping"
    bl_options = {"REGISTER"}

    filepath: bpy.props.StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"},
                                       description="JSON file to write")
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})
    check_existing: bpy.props.BoolProperty(default=True, options={"HIDDEN"})
    role: bpy.props.EnumProperty(name="Armature", items=ROLE_ITEMS, default="TARGET",
                                 description="Which of the panel's armatures")
    armature: bpy.props.StringProperty(name="Armature Name", default="", options={"SKIP_SAVE"},
                                     description="Armature name (default: the panel's source or target)")

    def invoke(self, context, _event):
        try:
            obj = mapping_edit.armature_for(context, self.role, self.armature)
            folder = mapping_edit.presets_dir()
        except (R2ETError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if not self.filepath:
            self.filepath = str(folder / f"{bpy.path.clean_name(obj.name)}.json")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            obj = mapping_edit.armature_for(context, self.role, self.armature)
            if not self.filepath:
                raise R2ETError("No file given to save the bone mapping to")
            mapping = mapping_edit.from_object(obj)
            if not mapping.joints:
                raise R2ETError(f"'{obj.name}' has no bone mapping to save; click Detect first")
            path = Path(bpy.path.abspath(self.filepath))
            if path.suffix.lower() != ".json":
                path = path.with_name(path.name + ".json")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise R2ETError(f"Cannot create the folder '{path.parent}': {exc.strerror or exc}") from None
            mapping.save(path)
        except R2ETError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved the bone mapping of '{obj.name}' ({len(mapping.joints)} joints) to {path}")
        return {"FINISHED"}
