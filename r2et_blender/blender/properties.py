"""Scene settings of the add-on (``scene.r2et``): source, target, method, options, last report."""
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
    last_report: bpy.props.StringProperty(name="Last Report", default="")


CLASSES = [R2ETSceneSettings]


def attach() -> None:
    bpy.types.Scene.r2et = bpy.props.PointerProperty(type=R2ETSceneSettings)


def detach() -> None:
    if hasattr(bpy.types.Scene, "r2et"):
        del bpy.types.Scene.r2et
