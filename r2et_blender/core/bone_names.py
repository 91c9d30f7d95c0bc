"""Bone names as the bone mapping reads them (bpy-free): namespace prefixes stripped, lower case,
word tokens with a side (left / right in any spelling) and a role (hips, spine, arm, forearm, ...);
helper bones (twist, IK, fingers, end bones, face, hair, ...) get no role. Used by the generic
fallback of :mod:`.mapping` and by everything that matches bone names across rigs."""
from __future__ import annotations

import functools
import re

__all__ = ["strip_namespace", "normalize_name", "tokens_and_side", "classify", "stem"]


def strip_namespace(name: str) -> str:
    """``'Armature|mixamorig:Hips'`` -> ``'Hips'`` (case kept)."""
    name = str(name).strip()
    cut = max(name.rfind(":"), name.rfind("|"))
    rest = name[cut + 1:].strip()
    return rest if rest else name


def normalize_name(name: str) -> str:
    """Name used for matching: namespace prefix (up to the last ``:`` or ``|``) stripped, lower case."""
    return strip_namespace(name).lower()


_SIDE_TOKENS = {"l": "L", "left": "L", "lf": "L", "r": "R", "right": "R", "rt": "R"}

# Bones with any of these tokens never stand for a canonical joint.
_HELPER_TOKENS = frozenset("""
    twist roll share corrective latissimus pec bck fwd helper hlp dummy null nub end tip top site
    ik fk ikfk pole target tgt ctrl ctl con mch org tweak vis parent socket attach prop weapon gun
    finger thumb index middle mid ring pinky little palm metacarpal carpal heel
    eye eyes jaw tongue teeth lip lips brow ear nose cheek face facial adj sec hair ponytail
    breast bust skirt tail wing cape coat cloth hood
""".split())

# Roles, tried in this order (compound words before the plain ones they contain).
_ROLE_WORDS: tuple[tuple[str, frozenset[str]], ...] = (
    ("forearm", frozenset({"forearm", "lowerarm", "lowarm", "elbow"})),
    ("arm", frozenset({"upperarm", "uparm", "arm"})),
    ("upleg", frozenset({"upleg", "upperleg", "thigh"})),
    ("leg", frozenset({"lowerleg", "lowleg", "calf", "shin", "knee", "leg"})),
    ("toe", frozenset({"toe", "toebase", "ball"})),
    ("foot", frozenset({"foot", "ankle"})),
    ("hand", frozenset({"hand", "wrist"})),
    ("shoulder", frozenset({"clavicle", "clav", "collar", "collarbone", "shoulder", "shldr"})),
    ("hips", frozenset({"pelvis", "hip"})),
    ("spine", frozenset({"spine", "chest", "upperchest", "waist", "torso", "abdomen", "belly", "back"})),
    ("neck", frozenset({"neck"})),
    ("head", frozenset({"head"})),
)

_TOKEN_RE = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")


@functools.lru_cache(maxsize=4096)
def tokens_and_side(name: str) -> tuple[tuple[str, ...], str | None]:
    """Lower-case word tokens of a bone name (namespace stripped) and its side (L, R or None)."""
    tokens = tuple(t.lower() for t in _TOKEN_RE.findall(strip_namespace(name)))
    sides = {_SIDE_TOKENS[t] for t in tokens if t in _SIDE_TOKENS}
    return tokens, (sides.pop() if len(sides) == 1 else None)


@functools.lru_cache(maxsize=4096)
def classify(name: str) -> tuple[str | None, str | None]:
    """(side, role) of a bone name; role None for helper or unrecognised bones."""
    tokens, side = tokens_and_side(name)
    if any(t in _HELPER_TOKENS for t in tokens):
        return side, None
    words = [t for t in tokens if t not in _SIDE_TOKENS and not t.isdigit()]
    forms = set(words) | {a + b for a, b in zip(words, words[1:])}
    forms |= {f[:-1] for f in forms if f.endswith("s") and len(f) > 3}  # hips, toes
    for role, keys in _ROLE_WORDS:
        if forms & keys:
            if role == "hips" and side is not None:
                return side, ("upleg" if "hip" in forms else None)  # RightHip = thigh; pelvis.L = helper
            return side, role
    return side, None


def stem(name: str) -> str:
    """Name without trailing numbering: 'DEF-upper_arm.L.001' -> 'def-upper_arm.l'."""
    return re.sub(r"([._\-\s]*\d+)+$", "", normalize_name(name))
