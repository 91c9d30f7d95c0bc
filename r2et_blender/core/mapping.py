"""Automatic mapping of a rig's bones onto the 22 canonical joints (bpy-free).

A rig is given as a sequence of ``(bone_name, parent_name_or_None)`` pairs, in any order.

Detection, in order:

1. **Presets** (``presets/*.json``, data only): each lists candidate bone names per canonical joint.
   Names are compared case-insensitively after stripping any namespace prefix ending in ``:`` or
   ``|`` (``mixamorig:``, ``mixamorig1:``, ``Armature|``). Joints are resolved in the preset's
   ``resolve_order`` first, then in canonical order; each joint takes its first candidate present in
   the rig and not used yet, so one bone serves one joint. A preset whose result breaks the hierarchy
   is discarded. The best preset wins: all required joints found, then most joints, then fewest
   ambiguous matches (a candidate name matching several bones), then preset name.
2. **Generic fallback** when no preset maps every required joint: each bone gets a side (tokens
   ``left``/``l``/``right``/``r`` in any spelling: ``Left``, ``L_``, ``_L``, ``.L``, ``_l``, ``l_``,
   ``Bip01 L ...``) and a role from name words (hip/pelvis, spine/chest, neck, head,
   clavicle/shoulder/collar, upperarm/arm, forearm/lowerarm/elbow, hand/wrist, thigh/upleg,
   calf/shin/knee/leg, foot/ankle, toe/ball); helper bones (twist, IK, fingers, end bones, ORG/MCH,
   face, hair ...) get none. Limbs are then read from the hierarchy, from the hand / foot upwards: the
   arm-named bones above a hand are, nearest first, ForeArm, Arm and Shoulder, so a chain of only two
   (``RightShoulder > RightElbow > RightWrist``, the DeepMimic pitfall) maps the "shoulder" as the
   upper arm and leaves the clavicle missing. The spine is read from the path between the hips and
   the head, below the point where the arms attach.
3. **Validation** (:func:`validate_mapping`): required joints present, bones exist and are used once,
   each mapped joint lies below the bone of its nearest mapped canonical ancestor (unmapped bones in
   between are fine), and left/right are not swapped.
"""
from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from .bone_names import classify, normalize_name, stem, tokens_and_side
from .errors import MappingError
from .skeleton import JOINTS, JOINT_INDEX, PARENTS, REQUIRED_JOINTS

FORMAT_VERSION = 1
"""Version written under the ``"format"`` key of saved mappings."""

PRESET_DIR = Path(__file__).resolve().parent / "presets"

_SHOWN_BONES = 12  # bones listed in a "missing joints" error

Bones = Sequence[tuple[str, "str | None"]]


# --------------------------------------------------------------------------------------------------
# Mapping type


@dataclass
class BoneMapping:
    """Canonical joint name -> bone name, for the joints the rig has."""

    joints: dict[str, str]
    preset: str | None = None

    def bone(self, joint: str) -> str | None:
        """The bone mapped to ``joint`` (a canonical joint name), or None when it is missing."""
        if joint not in JOINT_INDEX:
            raise KeyError(f"unknown joint {joint!r}; expected one of {', '.join(JOINTS)}")
        return self.joints.get(joint)

    def missing(self) -> list[str]:
        """Canonical joints without a bone, in canonical order."""
        return [j for j in JOINTS if j not in self.joints]

    def to_dict(self) -> dict:
        return {
            "format": FORMAT_VERSION,
            "preset": self.preset,
            "joints": {j: self.joints[j] for j in JOINTS if j in self.joints},
        }

    @classmethod
    def from_dict(cls, d) -> BoneMapping:
        """Build from :meth:`to_dict` output; raises MappingError on malformed data."""
        if not isinstance(d, Mapping):
            raise MappingError(f"Bad bone mapping: expected a JSON object, got {type(d).__name__}")
        if "format" not in d:
            raise MappingError("Bad bone mapping: no \"format\" key (not a bone mapping file?)")
        fmt = d["format"]
        if isinstance(fmt, bool) or not isinstance(fmt, int):
            raise MappingError(f"Bad bone mapping: \"format\" must be an integer, got {fmt!r}")
        if fmt != FORMAT_VERSION:
            raise MappingError(
                f"Bad bone mapping: unsupported format version {fmt} (this version reads {FORMAT_VERSION})")
        preset = d.get("preset")
        if preset is not None and not isinstance(preset, str):
            raise MappingError(f"Bad bone mapping: \"preset\" must be a string or null, got {preset!r}")
        joints = d.get("joints")
        if not isinstance(joints, Mapping):
            raise MappingError("Bad bone mapping: \"joints\" must be an object of joint name -> bone name")
        out: dict[str, str] = {}
        used: dict[str, str] = {}
        for joint, bone in joints.items():
            if joint not in JOINT_INDEX:
                raise MappingError(
                    f"Bad bone mapping: unknown joint {joint!r} (expected one of the 22 canonical joints: "
                    f"{', '.join(JOINTS)})")
            if not isinstance(bone, str) or not bone:
                raise MappingError(f"Bad bone mapping: bone of {joint} must be a non-empty string, got {bone!r}")
            if bone in used:
                raise MappingError(f"Bad bone mapping: bone {bone!r} is used for both {used[bone]} and {joint}")
            used[bone] = joint
            out[joint] = bone
        return cls(joints=out, preset=preset)

    def save(self, path) -> None:
        text = json.dumps(self.to_dict(), indent=2) + "\n"
        try:
            Path(path).write_text(text, encoding="utf-8")
        except OSError as e:
            raise MappingError(f"Cannot write bone mapping file {str(path)!r}: {e.strerror or e}") from e

    @classmethod
    def load(cls, path) -> BoneMapping:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise MappingError(f"Cannot read bone mapping file {str(path)!r}: {e.strerror or e}") from e
        except UnicodeDecodeError as e:
            raise MappingError(f"Bone mapping file {str(path)!r} is not UTF-8 text") from e
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise MappingError(
                f"Bone mapping file {str(path)!r} is not valid JSON (line {e.lineno}, column {e.colno}: "
                f"{e.msg})") from e
        try:
            return cls.from_dict(data)
        except MappingError as e:
            raise MappingError(f"{e} in {str(path)!r}") from None


# --------------------------------------------------------------------------------------------------
# Rig hierarchy


class _Rig:
    """Bones with parent links, hierarchy order and name lookups."""

    def __init__(self, bones: Bones):
        self.parent: dict[str, str | None] = {}
        given: list[str] = []
        for item in bones:
            try:
                name, parent = item
            except (TypeError, ValueError):
                raise MappingError(f"Bad bone list entry {item!r}: expected (bone_name, parent_name_or_None)")
            if not isinstance(name, str) or not name:
                raise MappingError(f"Bad bone list entry {item!r}: the bone name must be a non-empty string")
            if parent is not None and not isinstance(parent, str):
                raise MappingError(f"Bad bone list entry {item!r}: the parent must be a bone name or None")
            if name in self.parent:
                raise MappingError(f"Bad bone list: bone {name!r} appears twice")
            self.parent[name] = parent
            given.append(name)
        for name, parent in self.parent.items():  # a parent outside the list makes a root
            if parent is not None and parent not in self.parent:
                self.parent[name] = None
        self.children: dict[str, list[str]] = {n: [] for n in given}
        for name in given:
            p = self.parent[name]
            if p is not None:
                self.children[p].append(name)
        # Depth-first, parents first, siblings in the given order.
        self.order: list[str] = []
        self.depth: dict[str, int] = {}
        for root in (n for n in given if self.parent[n] is None):
            stack = [(root, 0)]
            while stack:
                n, d = stack.pop()
                self.order.append(n)
                self.depth[n] = d
                stack.extend((c, d + 1) for c in reversed(self.children[n]))
        if len(self.order) != len(given):
            looped = sorted(n for n in given if n not in self.depth)
            raise MappingError(f"Bad bone list: parent loop through {', '.join(looped[:5])}")
        self.rank = {n: i for i, n in enumerate(self.order)}
        self.by_norm: dict[str, list[str]] = {}
        for n in self.order:
            self.by_norm.setdefault(normalize_name(n), []).append(n)

    def __contains__(self, name) -> bool:
        return name in self.parent

    def ancestors(self, name: str) -> list[str]:
        """Strict ancestors, nearest first."""
        out = []
        p = self.parent[name]
        while p is not None:
            out.append(p)
            p = self.parent[p]
        return out

    def is_ancestor(self, a: str, b: str) -> bool:
        """True when ``a`` is a strict ancestor of ``b``."""
        if self.depth[a] >= self.depth[b]:
            return False
        p = self.parent[b]
        while p is not None:
            if p == a:
                return True
            p = self.parent[p]
        return False

    def summary(self) -> str:
        shown = ", ".join(self.order[:_SHOWN_BONES])
        if not self.order:
            return "no bones"
        if len(self.order) > _SHOWN_BONES:
            shown += f", ... {len(self.order) - _SHOWN_BONES} more"
        return shown


def _as_rig(bones) -> _Rig:
    return bones if isinstance(bones, _Rig) else _Rig(bones)


# --------------------------------------------------------------------------------------------------
# Validation


def _joint_side(joint: str) -> str | None:
    return "L" if joint.startswith("Left") else "R" if joint.startswith("Right") else None


def _mapped_ancestor_joint(joint: str, joints: Mapping[str, str]) -> str | None:
    """Nearest canonical ancestor of ``joint`` that has a bone."""
    p = PARENTS[JOINT_INDEX[joint]]
    while p >= 0 and JOINTS[p] not in joints:
        p = PARENTS[p]
    return JOINTS[p] if p >= 0 else None


def _structure_problem(joints: Mapping[str, str], rig: _Rig) -> str | None:
    """First hierarchy / side problem of a mapping, or None (missing joints are not checked)."""
    for joint in JOINTS:
        if joint not in joints:
            continue
        anc = _mapped_ancestor_joint(joint, joints)
        if anc is not None and not rig.is_ancestor(joints[anc], joints[joint]):
            return (f"{joint} bone {joints[joint]!r} is not below {anc} bone {joints[anc]!r} "
                    "(check the hierarchy or the mapping)")
    for joint in JOINTS:
        side = _joint_side(joint)
        if side is None or joint not in joints:
            continue
        name_side = tokens_and_side(joints[joint])[1]
        if name_side is not None and name_side != side:
            return (f"left and right are swapped: {joint} is mapped to {joints[joint]!r}, "
                    f"a {'left' if name_side == 'L' else 'right'}-side bone")
    lefts = [j for j in JOINTS if _joint_side(j) == "L" and j in joints]
    rights = [j for j in JOINTS if _joint_side(j) == "R" and j in joints]
    for lj in lefts:
        for rj in rights:
            lb, rb = joints[lj], joints[rj]
            if rig.is_ancestor(lb, rb) or rig.is_ancestor(rb, lb):
                upper, lower = (lj, rj) if rig.is_ancestor(lb, rb) else (rj, lj)
                return (f"left and right are mixed up: {upper} bone {joints[upper]!r} is above "
                        f"{lower} bone {joints[lower]!r}")
    return None


def _missing_message(missing: Sequence[str], rig: _Rig, preset: str | None = None) -> str:
    where = f" with preset {preset!r}" if preset else ""
    return f"Cannot map rig{where}: missing {', '.join(missing)} (bones seen: {rig.summary()})"


def validate_mapping(mapping: BoneMapping, bones: Bones) -> None:
    """Raise MappingError unless ``mapping`` is a complete, consistent mapping of ``bones``."""
    rig = _as_rig(bones)
    joints = mapping.joints
    used: dict[str, str] = {}
    for joint, bone in joints.items():
        if joint not in JOINT_INDEX:
            raise MappingError(f"Cannot map rig: {joint!r} is not one of the 22 canonical joints")
        if bone not in rig:
            raise MappingError(f"Cannot map rig: {joint} is mapped to {bone!r}, which is not a bone of this rig "
                               f"(bones seen: {rig.summary()})")
        if bone in used:
            raise MappingError(f"Cannot map rig: bone {bone!r} is mapped to both {used[bone]} and {joint}")
        used[bone] = joint
    missing = [j for j in REQUIRED_JOINTS if j not in joints]
    if missing:
        raise MappingError(_missing_message(missing, rig))
    problem = _structure_problem(joints, rig)
    if problem:
        raise MappingError(f"Cannot map rig: {problem}")


# --------------------------------------------------------------------------------------------------
# Presets


def list_presets() -> list[str]:
    """Names of the shipped presets (file stems in ``presets/``), sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def _check_names(value, what: str, preset: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise MappingError(f"Bad preset {preset!r}: {what} must be a list of non-empty strings")
    return value


@functools.lru_cache(maxsize=None)
def _preset_text(name: str) -> str:
    if name not in list_presets():
        raise MappingError(f"Unknown bone mapping preset {name!r} (available: {', '.join(list_presets())})")
    return (PRESET_DIR / f"{name}.json").read_text(encoding="utf-8")


def load_preset(name: str) -> dict:
    """The parsed preset ``name`` (a fresh dict), checked for structure."""
    try:
        data = json.loads(_preset_text(name))
    except json.JSONDecodeError as e:
        raise MappingError(f"Bad preset {name!r}: not valid JSON (line {e.lineno}: {e.msg})") from e
    if not isinstance(data, dict) or not isinstance(data.get("joints"), dict):
        raise MappingError(f"Bad preset {name!r}: expected an object with a \"joints\" object")
    for joint, cands in data["joints"].items():
        if joint not in JOINT_INDEX:
            raise MappingError(f"Bad preset {name!r}: unknown joint {joint!r}")
        _check_names(cands, f"the candidates of {joint}", name)
    for joint in _check_names(data.get("resolve_order", []), "\"resolve_order\"", name):
        if joint not in JOINT_INDEX:
            raise MappingError(f"Bad preset {name!r}: unknown joint {joint!r} in \"resolve_order\"")
    _check_names(data.get("strip_prefixes", []), "\"strip_prefixes\"", name)
    return data


def _apply_preset(name: str, rig: _Rig) -> tuple[dict[str, str], int]:
    """Resolve a preset on a rig: (joint -> bone, number of ambiguous matches)."""
    data = load_preset(name)
    lookup = rig.by_norm
    prefixes = [p.lower() for p in data.get("strip_prefixes", [])]
    if prefixes:
        lookup = {k: list(v) for k, v in rig.by_norm.items()}
        for norm, names in rig.by_norm.items():
            for p in prefixes:
                if norm.startswith(p) and len(norm) > len(p):
                    lookup.setdefault(norm[len(p):], []).extend(names)
    order = list(dict.fromkeys([*data.get("resolve_order", []), *JOINTS]))
    joints: dict[str, str] = {}
    used: set[str] = set()
    ambiguous = 0
    for joint in order:
        for cand in data["joints"].get(joint, []):
            found = [b for b in lookup.get(cand.lower(), []) if b not in used]
            if found:
                found.sort(key=rig.rank.__getitem__)
                joints[joint] = found[0]
                used.add(found[0])
                ambiguous += len(found) > 1
                break
    return {j: joints[j] for j in JOINTS if j in joints}, ambiguous


# --------------------------------------------------------------------------------------------------
# Generic fallback: name tokens (:mod:`.bone_names`) + hierarchy

def _limb_groups(rig: _Rig, end: str, side: str, roles: frozenset[str]) -> list[str]:
    """Limb bones above ``end`` (nearest first), same side, with a role in ``roles``.

    The walk stops at the first bone without a side (the torso). Consecutive bones that are one
    split bone ('DEF-upper_arm.L', 'DEF-upper_arm.L.001') count once, as the upper one.
    """
    found: list[str] = []
    for b in rig.ancestors(end):
        s, role = classify(b)
        if s is None:
            break
        if s != side:
            return []
        if role in roles:
            if found and stem(found[-1]) == stem(b):
                found[-1] = b
            else:
                found.append(b)
    return found


_ARM_ROLES = frozenset({"forearm", "arm", "shoulder"})
_LEG_ROLES = frozenset({"leg", "upleg"})


def _generic_arm(rig: _Rig, side: str) -> dict[str, str]:
    pre = "Left" if side == "L" else "Right"
    best: tuple = ()
    result: dict[str, str] = {}
    for hand in rig.order:
        if classify(hand) != (side, "hand"):
            continue
        g = _limb_groups(rig, hand, side, _ARM_ROLES)
        found = {f"{pre}Hand": hand}
        # Nearest first: ForeArm, Arm, Shoulder. With two bones only (no clavicle) the upper one is
        # the upper arm whatever its name says (DeepMimic's 'RightShoulder').
        if len(g) >= 2 and classify(g[0])[1] == "forearm" and classify(g[1])[1] in ("arm", "shoulder"):
            found[f"{pre}ForeArm"] = g[0]
            found[f"{pre}Arm"] = g[1]
            if len(g) >= 3 and classify(g[2])[1] == "shoulder":
                found[f"{pre}Shoulder"] = g[2]
        key = (len(found), -rig.depth[hand])
        if key > best:
            best, result = key, found
    return result


def _generic_leg(rig: _Rig, side: str) -> dict[str, str]:
    pre = "Left" if side == "L" else "Right"
    best: tuple = ()
    result: dict[str, str] = {}
    for foot in rig.order:
        if classify(foot) != (side, "foot"):
            continue
        g = _limb_groups(rig, foot, side, _LEG_ROLES)
        found = {f"{pre}Foot": foot}
        if len(g) >= 2 and classify(g[0])[1] == "leg" and classify(g[1])[1] == "upleg":
            found[f"{pre}Leg"] = g[0]
            found[f"{pre}UpLeg"] = g[1]
        key = (len(found), -rig.depth[foot])
        if key > best:
            best, result = key, found
    if result:
        foot = result[f"{pre}Foot"]
        below = [b for b in rig.order if rig.is_ancestor(foot, b) and classify(b)[0] in (side, None)]
        toes = [b for b in below if classify(b)[1] == "toe"]
        # SMPL calls the toe 'foot' (below 'ankle'): a foot-named child of the foot is the toe.
        toes = toes or [b for b in rig.children[foot] if classify(b)[1] == "foot"]
        if toes:
            result[f"{pre}ToeBase"] = min(toes, key=lambda b: (rig.depth[b], rig.rank[b]))
    return result


def _chain_above(rig: _Rig, bone: str) -> list[str]:
    """The torso chain above ``bone`` (where the arms hang from), lowest first: while exactly one
    child has no side and a spine or neck role, follow it (Rigify's ``DEF-spine.004``,
    ``DEF-spine.005`` when the head bone is the chain's last)."""
    chain = []
    while True:
        kids = [c for c in rig.children[bone] if classify(c)[0] is None and classify(c)[1] in ("spine", "neck")]
        if len(kids) != 1:
            return chain
        bone = kids[0]
        chain.append(bone)


def _generic_mapping(bones: Bones) -> dict[str, str]:
    """Joint -> bone from name tokens and the hierarchy (may be incomplete)."""
    rig = _as_rig(bones)
    joints: dict[str, str] = {}
    for side in ("L", "R"):
        joints.update(_generic_leg(rig, side))
        joints.update(_generic_arm(rig, side))

    def above_all(b: str, keys: Sequence[str]) -> bool:
        return all(rig.is_ancestor(b, joints[k]) for k in keys if k in joints)

    legs = ("LeftUpLeg", "RightUpLeg")
    arms = [next((f"{p}{j}" for j in ("Shoulder", "Arm") if f"{p}{j}" in joints), f"{p}Arm")
            for p in ("Left", "Right")]
    # The torso path: root ... head (or, without a head, root ... the bone both arms hang from).
    heads = [b for b in rig.order if classify(b) == (None, "head")]
    head_from_chain: list[str] = []
    if heads:
        head = min(heads, key=lambda b: (rig.depth[b], rig.rank[b]))
        joints["Head"] = head
        path = list(reversed(rig.ancestors(head)))
    elif all(a in joints for a in arms):
        path = [b for b in reversed(rig.ancestors(joints[arms[0]])) if above_all(b, arms)]
        head_from_chain = _chain_above(rig, path[-1]) if path else []
        if head_from_chain:  # no head-named bone: the top of the torso chain above the arms is the head
            joints["Head"] = head_from_chain[-1]
    else:
        return joints
    hips = [b for b in path if classify(b) == (None, "hips") and above_all(b, legs)]
    if hips:
        joints["Hips"] = hips[0]
    else:
        common = [b for b in path if above_all(b, legs)]
        if common and any(k in joints for k in legs):
            joints["Hips"] = common[-1]
    start = path.index(joints["Hips"]) + 1 if "Hips" in joints else 0
    spine = [b for b in path[start:] if classify(b) == (None, "spine") and above_all(b, arms)]
    if len(spine) >= 2:
        joints["Spine"], joints["Spine2"] = spine[0], spine[-1]
        if len(spine) >= 3:
            joints["Spine1"] = spine[len(spine) // 2]
    elif spine:  # one spine bone between the hips and the neck: it carries the spine's rotation
        joints["Spine"] = spine[0]
    top = next((joints[j] for j in ("Spine2", "Spine") if j in joints), None)
    below = path[path.index(top) + 1:] if top is not None else path[start:]
    necks = [b for b in below if classify(b) == (None, "neck")]
    if necks:
        joints["Neck"] = necks[0]
    elif head_from_chain:  # a DEF-spine chain whose last bone is the head: the one below it is the neck
        if len(head_from_chain) >= 2:
            joints["Neck"] = head_from_chain[-2]
    return {j: joints[j] for j in JOINTS if j in joints}


# --------------------------------------------------------------------------------------------------
# Detection


def _count_required(joints: Mapping[str, str]) -> int:
    return sum(j in joints for j in REQUIRED_JOINTS)


def detect_mapping(
    bones: Bones,
    overrides: Mapping[str, str | None] | None = None,
    preset: str | None = None,
) -> BoneMapping:
    """Map ``bones`` onto the canonical joints (see the module docstring); raises MappingError.

    ``preset`` forces one preset (no fallback). ``overrides`` (joint -> bone, or None to drop an
    optional joint) are applied to the detected mapping, which may be incomplete before them; the
    result is validated.
    """
    rig = _as_rig(bones)
    if preset is not None:
        joints, _ = _apply_preset(preset, rig)
        if not overrides:
            missing = [j for j in REQUIRED_JOINTS if j not in joints]
            if missing:
                raise MappingError(_missing_message(missing, rig, preset))
        chosen = BoneMapping(joints, preset)
    else:
        chosen = _detect(rig)

    if overrides:
        joints = dict(chosen.joints)
        for joint, bone in overrides.items():
            if joint not in JOINT_INDEX:
                raise MappingError(f"Cannot override {joint!r}: not one of the 22 canonical joints "
                                   f"({', '.join(JOINTS)})")
            if bone is None:
                joints.pop(joint, None)
            elif not isinstance(bone, str) or bone not in rig:
                raise MappingError(f"Cannot override {joint}: {bone!r} is not a bone of this rig "
                                   f"(bones seen: {rig.summary()})")
            else:
                joints[joint] = bone
        chosen = BoneMapping({j: joints[j] for j in JOINTS if j in joints}, chosen.preset)
    validate_mapping(chosen, rig)
    return chosen


def detect_mapping_partial(bones: Bones) -> BoneMapping:
    """The best mapping detection finds for ``bones``, not validated: possibly incomplete (for a
    user to review and finish, e.g. in the add-on's mapping list). Never raises for a rig that
    cannot be mapped; its result may be empty."""
    return _detect(_as_rig(bones))


def _detect(rig: _Rig) -> BoneMapping:
    """Best mapping without overrides: a complete valid one if any, else the most complete one."""
    ranked = []
    for i, name in enumerate(list_presets()):
        joints, ambiguous = _apply_preset(name, rig)
        if not joints or _structure_problem(joints, rig):
            continue
        complete = _count_required(joints) == len(REQUIRED_JOINTS)
        ranked.append(((complete, len(joints), -ambiguous, -i), BoneMapping(joints, name)))
    ranked.sort(key=lambda r: r[0], reverse=True)
    if ranked and ranked[0][0][0]:
        return ranked[0][1]
    generic = _generic_mapping(rig)
    if _structure_problem(generic, rig):
        generic = {}
    if _count_required(generic) == len(REQUIRED_JOINTS):
        return BoneMapping(generic, None)
    # Nothing complete: keep the most complete attempt (overrides may finish it).
    best = BoneMapping(generic, None)
    for _, m in ranked:
        if _count_required(m.joints) > _count_required(best.joints):
            best = m
    return best


# --------------------------------------------------------------------------------------------------
# Extra bones


def match_extra_bones(source_bones: Bones, source_mapping: BoneMapping,
                      target_bones: Bones, target_mapping: BoneMapping) -> list[tuple[str, str]]:
    """(source_bone, target_bone) pairs of unmapped bones both rigs have, matched by
    :func:`normalize_name` (fingers, toes, end bones ...), in the target's hierarchy order.

    A name must be unique among each rig's unmapped bones, and the two bones must hang below the same
    mapped joint (or both below none).
    """
    src, tgt = _as_rig(source_bones), _as_rig(target_bones)
    src_joint = {b: j for j, b in source_mapping.joints.items()}
    tgt_joint = {b: j for j, b in target_mapping.joints.items()}

    def unmapped_by_norm(rig: _Rig, mapped: Mapping[str, str]) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for b in rig.order:
            if b not in mapped:
                out.setdefault(normalize_name(b), []).append(b)
        return out

    def owner(rig: _Rig, mapped: Mapping[str, str], b: str) -> str | None:
        return next((mapped[a] for a in rig.ancestors(b) if a in mapped), None)

    src_names = unmapped_by_norm(src, src_joint)
    tgt_names = unmapped_by_norm(tgt, tgt_joint)
    pairs = []
    for t in tgt.order:
        if t in tgt_joint:
            continue
        norm = normalize_name(t)
        s_list = src_names.get(norm, [])
        if len(s_list) != 1 or len(tgt_names[norm]) != 1:
            continue
        s = s_list[0]
        if owner(src, src_joint, s) == owner(tgt, tgt_joint, t):
            pairs.append((s, t))
    return pairs


__all__ = [
    "BoneMapping", "FORMAT_VERSION", "PRESET_DIR", "detect_mapping", "list_presets",
    "load_preset", "match_extra_bones", "validate_mapping",
]
