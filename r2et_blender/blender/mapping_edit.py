"""The editable bone mapping stored on an armature object (``Object.r2et_mapping``).

The list holds one entry per canonical joint (all 22, in canonical order); an empty bone means
the joint is not mapped. With ``Object.r2et_mapping_override`` on, ``r2et.retarget`` uses this
mapping instead of the automatic detection.
"""
from __future__ import annotations

from pathlib import Path

import bpy

from ..core.errors import MappingError, R2ETError
from ..core.mapping import BoneMapping, detect_mapping_partial, validate_mapping
from ..core.skeleton import JOINTS
from . import scene_reader
from .preferences import ADDON_ID


def fill(obj, mapping: BoneMapping) -> None:
    """Replace the armature's list with ``mapping`` (every canonical joint, empty when unmapped)."""
    items = obj.r2et_mapping
    items.clear()
    for joint in JOINTS:
        item = items.add()
        item.joint = joint
        item.bone = mapping.joints.get(joint, "")
    obj.r2et_mapping_preset = mapping.preset or ""
    obj.r2et_mapping_index = min(obj.r2et_mapping_index, len(items) - 1) if len(items) else 0


def from_object(obj) -> BoneMapping:
    """The armature's edited mapping (entries with a bone), in canonical order."""
    joints = {item.joint: item.bone for item in obj.r2et_mapping if item.bone}
    return BoneMapping({j: joints[j] for j in JOINTS if j in joints}, obj.r2et_mapping_preset or None)


def detect(obj) -> BoneMapping:
    """The automatic mapping of the armature, possibly incomplete (for review)."""
    if obj is None or obj.type != "ARMATURE":
        raise R2ETError("Choose an armature to detect its bone mapping")
    try:
        return detect_mapping_partial(scene_reader.bone_list(obj))
    except MappingError as exc:
        raise MappingError(f"Cannot detect a bone mapping for '{obj.name}': {exc}") from None


def problem(obj, mapping: BoneMapping | None = None) -> str | None:
    """Why ``mapping`` (default: the armature's edited one) cannot be used on ``obj``, or None."""
    mapping = from_object(obj) if mapping is None else mapping
    try:
        validate_mapping(mapping, scene_reader.bone_list(obj))
    except MappingError as exc:
        return str(exc)
    return None


def override(obj) -> BoneMapping | None:
    """The mapping ``r2et.retarget`` must use for ``obj``: the edited one when its override is on
    (validated; raises MappingError, one line), else None (automatic detection)."""
    if obj is None or not getattr(obj, "r2et_mapping_override", False):
        return None
    if not len(obj.r2et_mapping):
        raise MappingError(f"'{obj.name}' uses an edited bone mapping, but its list is empty; "
                           "click Detect in the Bone Mapping panel or turn the edited mapping off")
    mapping = from_object(obj)
    why = problem(obj, mapping)
    if why:
        raise MappingError(f"Edited bone mapping of '{obj.name}': {why}")
    return mapping


def presets_dir() -> Path:
    """Default folder of saved mappings: ``<extension user folder>/mappings`` (created)."""
    try:
        base = Path(bpy.utils.extension_path_user(ADDON_ID, create=True))
    except (ValueError, KeyError):  # not running as an extension (dev package)
        base = Path(bpy.utils.user_resource("CONFIG", path="r2et_blender", create=True))
    folder = base / "mappings"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def armature_for(context, role: str, name: str = ""):
    """The armature the mapping operators act on: ``name`` if given, else the panel's source or
    target. Raises R2ETError."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise R2ETError(f"No object named '{name}'")
    else:
        obj = getattr(context.scene.r2et, role.lower())
        if obj is None:
            raise R2ETError(f"Choose a {role.lower()} armature in the R²ET panel first")
    if obj.type != "ARMATURE":
        raise R2ETError(f"'{obj.name}' is not an armature")
    return obj
