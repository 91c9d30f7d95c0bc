"""Settings of the add-on: the scene's (``scene.r2et``: source, target, method, options, last
report) and each armature's editable bone mapping (``Object.r2et_mapping`` and its flags)."""
from __future__ import annotations

import bpy

from ..core.methods import available_methods, get_method


def _is_armature(_self, obj) -> bool:
    return obj.type == "ARMATURE"


def _method_items(_self, _context):
    items = [("auto", "Auto", "R²ET when its weights are installed, else Copy")]
    for name in available_methods():
        m = get_method(name)
        items.append((name, m.label, m.description))
    _method_items.cache = items  # Blender needs the strings kept alive
    return items


class R2ETSceneSettings(bpy.types.PropertyGroup):
    source: bpy.props.PointerProperty(name="Source", type=bpy.types.Object, poll=_is_armature,
                                      description="Armature whose action is retargeted")
    target: bpy.props.PointerProperty(name="Target", type=bpy.types.Object, poll=_is_armature,
                                      description="Armature (with its skinned mesh) that receives the motion")
    method: bpy.props.EnumProperty(name="Method", items=_method_items, description="Retargeting method")
    copy_extras: bpy.props.BoolProperty(name="Copy Extra Bones", default=True,
                                        description="Also copy bones both rigs have outside the 22 joints (fingers, ...)")
    show_readout: bpy.props.BoolProperty(
        name="Quality Readout", default=True,
        description="After each run, measure penetration % and hand contact of Copy vs the result on the target's mesh")
    last_report: bpy.props.StringProperty(name="Last Report", default="")
    last_readout: bpy.props.StringProperty(name="Last Readout", default="",
                                           description="The last run's readout (one line per action)")


class R2ETMappingEntry(bpy.types.PropertyGroup):
    """One canonical joint of an armature's edited bone mapping (empty bone = not mapped)."""

    joint: bpy.props.StringProperty(name="Joint", description="Canonical joint (one of the 22)")
    bone: bpy.props.StringProperty(name="Bone", description="Bone of this armature mapped to the joint (empty: none)")


CLASSES = [R2ETSceneSettings, R2ETMappingEntry]

_OBJECT_PROPS = ("r2et_mapping", "r2et_mapping_index", "r2et_mapping_override", "r2et_mapping_preset")


def attach() -> None:
    bpy.types.Scene.r2et = bpy.props.PointerProperty(type=R2ETSceneSettings)
    bpy.types.Object.r2et_mapping = bpy.props.CollectionProperty(
        type=R2ETMappingEntry, name="Bone Mapping", description="Edited joint -> bone mapping of this armature")
    bpy.types.Object.r2et_mapping_index = bpy.props.IntProperty(name="Active Joint", default=0, min=0)
    bpy.types.Object.r2et_mapping_override = bpy.props.BoolProperty(
        name="Use Edited Mapping", default=False,
        description="Retarget with the bone mapping edited in the list instead of the automatic detection")
    bpy.types.Object.r2et_mapping_preset = bpy.props.StringProperty(
        name="Preset", default="", description="Preset the edited mapping came from")


def detach() -> None:
    for name in _OBJECT_PROPS:
        if hasattr(bpy.types.Object, name):
            delattr(bpy.types.Object, name)
    if hasattr(bpy.types.Scene, "r2et"):
        del bpy.types.Scene.r2et
