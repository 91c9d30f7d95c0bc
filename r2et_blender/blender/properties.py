"""Settings of the add-on: the scene's (``scene.r2et``: source, target, method, options, last
report), each armature's editable bone mapping (``Object.r2et_mapping`` and its flags) and each
target's balance settings (``Object.r2et_balance``: strength k and, per joint the shape module
moves, mode / gain / fixed weight; animatable, see ``balance.py``)."""
from __future__ import annotations

import bpy

from ..core.balance_spec import DEFAULTS, RANGES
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


def _on_balance(self, context) -> None:
    from .balance import on_setting_changed

    on_setting_changed(self, context)


def _balance_mode_items():
    from .balance import MODES

    return MODES


class R2ETBalanceJoint(bpy.types.PropertyGroup):
    """Balance of one joint: how much of the shape-aware result replaces the semantic one."""

    mode: bpy.props.EnumProperty(
        name="Mode", items=_balance_mode_items(), default="learned", update=_on_balance,
        description="Learned: the network's gate w scaled by k and the gain; Fixed: a constant weight")
    gain: bpy.props.FloatProperty(
        name="Gain", min=RANGES["gain"][0], max=RANGES["gain"][1], default=DEFAULTS["gain"], update=_on_balance,
        description="Learned mode: t = k · gain · w (0 = semantics only, 1 = the network's balance)")
    weight: bpy.props.FloatProperty(
        name="Weight", min=RANGES["weight"][0], max=RANGES["weight"][1], default=DEFAULTS["weight"],
        update=_on_balance,
        description="Fixed mode: t = weight (0 = semantics-preserving pose, 1 = penetration-free pose)")


class R2ETBalanceSettings(bpy.types.PropertyGroup):
    """Balance of a target's R²ET result (paper Fig. 8): strength and one entry per shape joint."""

    strength: bpy.props.FloatProperty(
        name="Strength", min=RANGES["strength"][0], max=RANGES["strength"][1], default=DEFAULTS["strength"],
        update=_on_balance,
        description="Global strength k of the learned balance (t = k · gain · w); the model's default is 0.8")
    status: bpy.props.StringProperty(name="Status", default="", options=set(),
                                     description="Last problem re-blending this armature's action")


def _add_balance_joints() -> None:
    from .balance import BALANCE_JOINTS

    for name in BALANCE_JOINTS:  # one entry per joint: r2et_balance.<Joint>.mode / gain / weight
        R2ETBalanceSettings.__annotations__[name] = bpy.props.PointerProperty(type=R2ETBalanceJoint, name=name)


_add_balance_joints()

CLASSES = [R2ETSceneSettings, R2ETMappingEntry, R2ETBalanceJoint, R2ETBalanceSettings]

_OBJECT_PROPS = ("r2et_mapping", "r2et_mapping_index", "r2et_mapping_override", "r2et_mapping_preset",
                 "r2et_balance")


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
    bpy.types.Object.r2et_balance = bpy.props.PointerProperty(
        type=R2ETBalanceSettings, name="R²ET Balance",
        description="Balance between the semantics-preserving and the penetration-free pose of this "
                    "target's R²ET result")


def detach() -> None:
    for name in _OBJECT_PROPS:
        if hasattr(bpy.types.Object, name):
            delattr(bpy.types.Object, name)
    if hasattr(bpy.types.Scene, "r2et"):
        del bpy.types.Scene.r2et
