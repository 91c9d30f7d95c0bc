"""Synthetic skinned humanoid test characters, built in the current ``bpy`` scene.

``build_character`` makes an armature (Mixamo, Unreal or Rigify bone names and hierarchy) and,
optionally, a low-poly skinned mesh parented to it with an Armature modifier. Everything is
deterministic and built with ``bpy.data`` plus one edit-mode round trip, so it runs headless.

Character space (before the object transform): metres, Z up, the character faces -Y (Blender's
front view), its left side is +X, feet on the floor (z = 0). The same anatomy is used for every
convention, so the canonical joints (``CANONICAL_NAMES``) of two characters built with the same
proportions sit at the same places whatever their convention, units or axis convention.

Proportions: the head top is at exactly ``height`` whatever ``leg_scale``: ``leg_scale`` multiplies
the leg length (hip joint to ankle) relative to the rest of the body, and the whole figure is then
scaled vertically back to ``height`` (longer legs, shorter torso and head). The arm span (fingertip
joints, T-pose) is ``height * arm_scale``; ``width_scale`` multiplies the shoulder (0.23 h between
the shoulder joints), hip and torso widths.
"""
from __future__ import annotations

import math

import numpy as np

from rig_meshes import _build_mesh, _unit  # the mesh half (tests/rig_meshes.py)

CONVENTIONS: tuple[str, ...] = ("mixamo", "ue", "rigify")
RESTS: tuple[str, ...] = ("T", "A", "zero")

_CANON_LEFT = {
    "mixamo": {
        "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine1", "Spine2": "Spine2", "Neck": "Neck",
        "Head": "Head",
        "LeftUpLeg": "LeftUpLeg", "LeftLeg": "LeftLeg", "LeftFoot": "LeftFoot",
        "LeftToeBase": "LeftToeBase", "LeftShoulder": "LeftShoulder", "LeftArm": "LeftArm",
        "LeftForeArm": "LeftForeArm", "LeftHand": "LeftHand",
    },
    "ue": {
        "Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_03",
        "Neck": "neck_01", "Head": "head",
        "LeftUpLeg": "thigh_l", "LeftLeg": "calf_l", "LeftFoot": "foot_l", "LeftToeBase": "ball_l",
        "LeftShoulder": "clavicle_l", "LeftArm": "upperarm_l", "LeftForeArm": "lowerarm_l",
        "LeftHand": "hand_l",
    },
    "rigify": {
        "Hips": "DEF-spine", "Spine": "DEF-spine.001", "Spine1": "DEF-spine.002",
        "Spine2": "DEF-spine.003", "Neck": "DEF-spine.004", "Head": "DEF-spine.006",
        "LeftUpLeg": "DEF-thigh.L", "LeftLeg": "DEF-shin.L", "LeftFoot": "DEF-foot.L",
        "LeftToeBase": "DEF-toe.L", "LeftShoulder": "DEF-shoulder.L", "LeftArm": "DEF-upper_arm.L",
        "LeftForeArm": "DEF-forearm.L", "LeftHand": "DEF-hand.L",
    },
}


def _mirror_name(convention: str, name: str) -> str:
    if convention == "mixamo":
        return name.replace("Left", "Right")
    if convention == "ue":
        return name[:-2] + "_r" if name.endswith("_l") else name
    return name[:-2] + ".R" if name.endswith(".L") else name


def _full_canon(convention: str) -> dict[str, str]:
    out = {}
    for canon, bone in _CANON_LEFT[convention].items():
        out[canon] = bone
        if canon.startswith("Left"):
            out["Right" + canon[4:]] = _mirror_name(convention, bone)
    return out


CANONICAL_NAMES: dict[str, dict[str, str]] = {c: _full_canon(c) for c in CONVENTIONS}
"""Per convention: canonical 22-joint name (``r2et_blender.core.skeleton.JOINTS``) -> bone name
(without prefix). The canonical joint is the bone's head."""

HEAD_TOP: dict[str, tuple[str, str]] = {
    "mixamo": ("HeadTop_End", "head"), "ue": ("head", "tail"), "rigify": ("DEF-spine.006", "tail"),
}
"""Per convention: (bone, "head" | "tail") whose position is the top of the head."""


# --------------------------------------------------------------------------------------------
# small geometry helpers


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# --------------------------------------------------------------------------------------------
# anatomy (T-pose joint positions in character space)


def _anatomy(height, arm_scale, leg_scale, width_scale):
    if height <= 0 or leg_scale <= 0 or width_scale <= 0 or arm_scale <= 0:
        raise ValueError("height, arm_scale, leg_scale, width_scale must be > 0")
    hip0 = 0.045 + 0.445 * leg_scale  # hip-joint height in (unnormalised) height units
    u = height / (hip0 + 0.51)  # so that the head top is at `height`
    w = width_scale
    wu = width_scale * height  # horizontal body dimensions follow the height, not the legs

    def zu(z0):  # upper body, z0 given for leg_scale 1 (hip joint at 0.49)
        return (hip0 + (z0 - 0.49)) * u

    def zl(z0):  # legs between ankle (0.045) and hip joint (0.49)
        return (0.045 + (z0 - 0.045) * leg_scale) * u

    P = {}
    P["hips"] = np.array([0.0, 0.0, zu(0.53)])
    P["spine"] = np.array([0.0, 0.004 * u, zu(0.59)])
    P["spine1"] = np.array([0.0, 0.008 * u, zu(0.655)])
    P["spine2"] = np.array([0.0, 0.010 * u, zu(0.725)])
    P["neck"] = np.array([0.0, 0.006 * u, zu(0.82)])
    P["neck_mid"] = np.array([0.0, 0.003 * u, zu(0.848)])
    P["head"] = np.array([0.0, 0.0, zu(0.875)])
    P["top"] = np.array([0.0, -0.008 * u, zu(1.0)])

    shoulder_x = 0.115 * wu
    arm_len = 0.5 * height * arm_scale - shoulder_x  # shoulder joint -> fingertip
    if arm_len < 0.15 * height:
        raise ValueError("arm_scale too small for this width_scale")
    upper, fore, hand = 0.42 * arm_len, 0.33 * arm_len, 0.25 * arm_len
    meta = {"u": u, "w": w, "wu": wu, "hand_len": hand}
    for S, s in (("L", 1.0), ("R", -1.0)):
        d = np.array([s, 0.0, 0.0])
        sh = np.array([s * shoulder_x, 0.004 * u, zu(0.81)])
        P["clav_" + S] = np.array([s * 0.02 * wu, -0.006 * u, zu(0.80)])
        P["shoulder_" + S] = sh
        P["elbow_" + S] = sh + d * upper
        wrist = sh + d * (upper + fore)
        P["wrist_" + S] = wrist
        P["knuckle_" + S] = wrist + d * 0.45 * hand + np.array([0.0, -0.004 * u, 0.0])
        for finger, yoff, start in (("index", -0.016, 0.45), ("middle", -0.004, 0.45),
                                    ("pinky", 0.018, 0.42)):
            k = wrist + d * start * hand + np.array([0.0, yoff * u, 0.0])
            P[f"{finger}1_{S}"] = k
            P[f"{finger}2_{S}"] = k + d * 0.30 * hand
            P[f"{finger}tip_{S}"] = k + d * (0.55 - (start - 0.45)) * hand
        tdir = _unit([s * 0.75, -0.66, -0.05])
        t1 = wrist + d * 0.10 * hand + np.array([0.0, -0.016 * u, -0.006 * u])
        P["thumb1_" + S] = t1
        P["thumb2_" + S] = t1 + tdir * 0.22 * hand
        P["thumbtip_" + S] = t1 + tdir * 0.40 * hand

        x = s * 0.055 * wu
        P["hip_" + S] = np.array([x, 0.0, zu(0.49)])
        P["knee_" + S] = np.array([x, 0.0, zl(0.285)])
        P["ankle_" + S] = np.array([x, 0.0, zl(0.045)])
        P["toe_" + S] = np.array([x, -0.075 * u, 0.010 * u])
        P["toeend_" + S] = np.array([x, -0.115 * u, 0.010 * u])
        P["heel_" + S] = np.array([x, 0.040 * u, 0.0])
    return P, meta


# --------------------------------------------------------------------------------------------
# bone specifications


class _B:
    """One bone in character space. ``hint``: ("x" | "z", vector) axis hint for the roll, or None
    for roll 0 (in armature data space). ``side``: +1 / -1 for bones that move with the left /
    right arm in the A rest pose, 0 otherwise."""

    __slots__ = ("name", "parent", "head", "tail", "hint", "deform", "side")

    def __init__(self, name, parent, head, tail, hint=None, deform=True, side=0):
        self.name, self.parent = name, parent
        self.head, self.tail = np.array(head, float), np.array(tail, float)
        self.hint, self.deform, self.side = hint, deform, side


_FINGERS = {
    "mixamo": ("Index", "Middle", "Pinky", "Thumb"),
    "ue": ("index", "middle", "pinky", "thumb"),
    "rigify": ("f_index", "f_middle", "f_pinky", "thumb"),
}


def _lerp(a, b, t):
    return a + (b - a) * t


def _bones(convention, P, meta, fingers, twist_bones):
    """Bone list (parents before children) and skin chains (bone names along each mesh part)."""
    u = meta["u"]
    up, fwd, back = np.array([0.0, 0, 1]), np.array([0.0, -1, 0]), np.array([0.0, 1, 0])
    bones: list[_B] = []
    chains: dict[str, list[str]] = {}
    twist: dict[str, str] = {}
    finger_keys = ("index", "middle", "pinky", "thumb") if fingers else ("index",)

    def add(*a, **k):
        bones.append(_B(*a, **k))

    if convention == "mixamo":
        add("Hips", None, P["hips"], P["spine"])
        add("Spine", "Hips", P["spine"], P["spine1"])
        add("Spine1", "Spine", P["spine1"], P["spine2"])
        add("Spine2", "Spine1", P["spine2"], P["neck"])
        add("Neck", "Spine2", P["neck"], P["head"])
        add("Head", "Neck", P["head"], P["top"])
        add("HeadTop_End", "Head", P["top"], P["top"] + up * 0.06 * u)
        chains["torso"] = ["Hips", "Spine", "Spine1", "Spine2", "Neck"]
        chains["neck"] = ["Spine2", "Neck", "Head"]
        chains["head"] = ["Neck", "Head"]
        for S, side in (("L", 1), ("R", -1)):
            n = "Left" if side > 0 else "Right"
            add(f"{n}Shoulder", "Spine2", P["clav_" + S], P["shoulder_" + S])
            add(f"{n}Arm", f"{n}Shoulder", P["shoulder_" + S], P["elbow_" + S], side=side)
            add(f"{n}ForeArm", f"{n}Arm", P["elbow_" + S], P["wrist_" + S], side=side)
            add(f"{n}Hand", f"{n}ForeArm", P["wrist_" + S], P["knuckle_" + S], side=side)
            for key, fname in zip(("index", "middle", "pinky", "thumb"), _FINGERS["mixamo"]):
                if key not in finger_keys:
                    continue
                b1, b2 = f"{n}Hand{fname}1", f"{n}Hand{fname}2"
                add(b1, f"{n}Hand", P[f"{key}1_{S}"], P[f"{key}2_{S}"], side=side)
                add(b2, b1, P[f"{key}2_{S}"], P[f"{key}tip_{S}"], side=side)
                chains[f"finger_{key}_{S}"] = [f"{n}Hand", b1, b2]
            add(f"{n}UpLeg", "Hips", P["hip_" + S], P["knee_" + S])
            add(f"{n}Leg", f"{n}UpLeg", P["knee_" + S], P["ankle_" + S])
            add(f"{n}Foot", f"{n}Leg", P["ankle_" + S], P["toe_" + S])
            add(f"{n}ToeBase", f"{n}Foot", P["toe_" + S], P["toeend_" + S])
            add(f"{n}Toe_End", f"{n}ToeBase", P["toeend_" + S], P["toeend_" + S] + fwd * 0.03 * u)
            chains["arm_" + S] = [f"{n}Shoulder", f"{n}Arm", f"{n}ForeArm", f"{n}Hand"]
            chains["hand_" + S] = [f"{n}ForeArm", f"{n}Hand"]
            chains["leg_" + S] = ["Hips", f"{n}UpLeg", f"{n}Leg", f"{n}Foot"]
            chains["foot_" + S] = [f"{n}Foot", f"{n}ToeBase"]

    elif convention == "ue":
        # Unreal-like rolls: X axis forward on the spine and legs, X up on the arms; mirrored
        # (negated) on the right side.
        add("root", None, [0, 0, 0], up * 0.1 * u, hint=("x", fwd))
        add("pelvis", "root", P["hips"], P["spine"], hint=("x", fwd))
        add("spine_01", "pelvis", P["spine"], P["spine1"], hint=("x", fwd))
        add("spine_02", "spine_01", P["spine1"], P["spine2"], hint=("x", fwd))
        add("spine_03", "spine_02", P["spine2"], P["neck"], hint=("x", fwd))
        add("neck_01", "spine_03", P["neck"], P["head"], hint=("x", fwd))
        add("head", "neck_01", P["head"], P["top"], hint=("x", fwd))
        chains["torso"] = ["pelvis", "spine_01", "spine_02", "spine_03", "neck_01"]
        chains["neck"] = ["spine_03", "neck_01", "head"]
        chains["head"] = ["neck_01", "head"]
        for S, side in (("L", 1), ("R", -1)):
            x = "_l" if side > 0 else "_r"
            h_up = ("x", up * side)
            h_fwd = ("x", fwd * side)
            add("clavicle" + x, "spine_03", P["clav_" + S], P["shoulder_" + S], hint=h_up)
            add("upperarm" + x, "clavicle" + x, P["shoulder_" + S], P["elbow_" + S], hint=h_up,
                side=side)
            add("lowerarm" + x, "upperarm" + x, P["elbow_" + S], P["wrist_" + S], hint=h_up,
                side=side)
            add("hand" + x, "lowerarm" + x, P["wrist_" + S], P["knuckle_" + S], hint=h_up,
                side=side)
            for key in finger_keys:
                b1, b2 = f"{key}_01{x}", f"{key}_02{x}"
                add(b1, "hand" + x, P[f"{key}1_{S}"], P[f"{key}2_{S}"], hint=h_up, side=side)
                add(b2, b1, P[f"{key}2_{S}"], P[f"{key}tip_{S}"], hint=h_up, side=side)
                chains[f"finger_{key}_{S}"] = ["hand" + x, b1, b2]
            add("thigh" + x, "pelvis", P["hip_" + S], P["knee_" + S], hint=h_fwd)
            add("calf" + x, "thigh" + x, P["knee_" + S], P["ankle_" + S], hint=h_fwd)
            add("foot" + x, "calf" + x, P["ankle_" + S], P["toe_" + S], hint=h_up)
            add("ball" + x, "foot" + x, P["toe_" + S], P["toeend_" + S], hint=h_up)
            if twist_bones:
                for limb, a, b, hint, sd in (("upperarm", "shoulder", "elbow", h_up, side),
                                             ("lowerarm", "elbow", "wrist", h_up, side),
                                             ("thigh", "hip", "knee", h_fwd, 0),
                                             ("calf", "knee", "ankle", h_fwd, 0)):
                    pa, pb = P[f"{a}_{S}"], P[f"{b}_{S}"]
                    tw = f"{limb}_twist_01{x}"
                    add(tw, limb + x, _lerp(pa, pb, 0.5), _lerp(pa, pb, 0.75), hint=hint, side=sd)
                    twist[limb + x] = tw
            chains["arm_" + S] = ["clavicle" + x, "upperarm" + x, "lowerarm" + x, "hand" + x]
            chains["hand_" + S] = ["lowerarm" + x, "hand" + x]
            chains["leg_" + S] = ["pelvis", "thigh" + x, "calf" + x, "foot" + x]
            chains["foot_" + S] = ["foot" + x, "ball" + x]

    elif convention == "rigify":
        # Rigify-like rolls: Z axis forward on spine, arms and legs, up on hands, fingers and feet;
        # the right side mirrors the left (roll negated).
        hz_f = ("z", fwd)
        sp = ["DEF-spine"] + [f"DEF-spine.{i:03d}" for i in range(1, 7)]
        pts = ["hips", "spine", "spine1", "spine2", "neck", "neck_mid", "head", "top"]
        for i, name in enumerate(sp):
            add(name, sp[i - 1] if i else None, P[pts[i]], P[pts[i + 1]], hint=hz_f)
        chains["torso"] = sp[:5]
        chains["neck"] = sp[3:7]
        chains["head"] = sp[5:7]
        add("root", None, [0, 0, 0], back * 0.25 * u, deform=False)
        add("torso", "root", P["hips"] + back * 0.08 * u, P["hips"] + back * 0.2 * u, deform=False)
        for S, side in (("L", 1), ("R", -1)):
            def m(v, side=side):  # mirror a hint for the right side (Rigify symmetrised rolls)
                return np.array([v[0] * side, v[1], v[2]])
            hz_f, hz_u, hz_a = ("z", m(fwd)), ("z", m(up)), ("z", m(_unit([0.0, -1.0, -0.4])))
            sh, el, wr = P["shoulder_" + S], P["elbow_" + S], P["wrist_" + S]
            hp, kn, an = P["hip_" + S], P["knee_" + S], P["ankle_" + S]
            add(f"DEF-shoulder.{S}", "DEF-spine.003", P["clav_" + S], sh, hint=hz_u)
            if twist_bones:
                add(f"DEF-upper_arm.{S}", f"DEF-shoulder.{S}", sh, _lerp(sh, el, 0.5), hint=hz_a,
                    side=side)
                add(f"DEF-upper_arm.{S}.001", f"DEF-upper_arm.{S}", _lerp(sh, el, 0.5), el,
                    hint=hz_a, side=side)
                add(f"DEF-forearm.{S}", f"DEF-upper_arm.{S}.001", el, _lerp(el, wr, 0.5), hint=hz_a,
                    side=side)
                add(f"DEF-forearm.{S}.001", f"DEF-forearm.{S}", _lerp(el, wr, 0.5), wr, hint=hz_a,
                    side=side)
                add(f"DEF-hand.{S}", f"DEF-forearm.{S}.001", wr, P["knuckle_" + S], hint=hz_u,
                    side=side)
                arm = [f"DEF-shoulder.{S}", f"DEF-upper_arm.{S}", f"DEF-upper_arm.{S}.001",
                       f"DEF-forearm.{S}", f"DEF-forearm.{S}.001", f"DEF-hand.{S}"]
            else:
                add(f"DEF-upper_arm.{S}", f"DEF-shoulder.{S}", sh, el, hint=hz_a, side=side)
                add(f"DEF-forearm.{S}", f"DEF-upper_arm.{S}", el, wr, hint=hz_a, side=side)
                add(f"DEF-hand.{S}", f"DEF-forearm.{S}", wr, P["knuckle_" + S], hint=hz_u,
                    side=side)
                arm = [f"DEF-shoulder.{S}", f"DEF-upper_arm.{S}", f"DEF-forearm.{S}",
                       f"DEF-hand.{S}"]
            for key, fname in zip(("index", "middle", "pinky", "thumb"), _FINGERS["rigify"]):
                if key not in finger_keys:
                    continue
                b1, b2 = f"DEF-{fname}.01.{S}", f"DEF-{fname}.02.{S}"
                add(b1, f"DEF-hand.{S}", P[f"{key}1_{S}"], P[f"{key}2_{S}"], hint=hz_u, side=side)
                add(b2, b1, P[f"{key}2_{S}"], P[f"{key}tip_{S}"], hint=hz_u, side=side)
                chains[f"finger_{key}_{S}"] = [f"DEF-hand.{S}", b1, b2]
            if twist_bones:
                add(f"DEF-thigh.{S}", "DEF-spine", hp, _lerp(hp, kn, 0.5), hint=hz_f)
                add(f"DEF-thigh.{S}.001", f"DEF-thigh.{S}", _lerp(hp, kn, 0.5), kn, hint=hz_f)
                add(f"DEF-shin.{S}", f"DEF-thigh.{S}.001", kn, _lerp(kn, an, 0.5), hint=hz_f)
                add(f"DEF-shin.{S}.001", f"DEF-shin.{S}", _lerp(kn, an, 0.5), an, hint=hz_f)
                add(f"DEF-foot.{S}", f"DEF-shin.{S}.001", an, P["toe_" + S], hint=hz_u)
                leg = ["DEF-spine", f"DEF-thigh.{S}", f"DEF-thigh.{S}.001", f"DEF-shin.{S}",
                       f"DEF-shin.{S}.001", f"DEF-foot.{S}"]
            else:
                add(f"DEF-thigh.{S}", "DEF-spine", hp, kn, hint=hz_f)
                add(f"DEF-shin.{S}", f"DEF-thigh.{S}", kn, an, hint=hz_f)
                add(f"DEF-foot.{S}", f"DEF-shin.{S}", an, P["toe_" + S], hint=hz_u)
                leg = ["DEF-spine", f"DEF-thigh.{S}", f"DEF-shin.{S}", f"DEF-foot.{S}"]
            add(f"DEF-toe.{S}", f"DEF-foot.{S}", P["toe_" + S], P["toeend_" + S], hint=hz_u)
            add(f"hand_ik.{S}", "root", wr, wr + np.array([side, 0.0, 0.0]) * 0.08 * u,
                deform=False, side=side)
            add(f"foot_ik.{S}", "root", P["heel_" + S], P["toeend_" + S] * [1, 1, 0],
                deform=False)
            chains["arm_" + S] = arm
            chains["hand_" + S] = [arm[-2], arm[-1]]
            chains["leg_" + S] = leg
            chains["foot_" + S] = [f"DEF-foot.{S}", f"DEF-toe.{S}"]
    else:
        raise ValueError(f"unknown convention {convention!r}; expected one of {CONVENTIONS}")
    return bones, chains, twist


# --------------------------------------------------------------------------------------------
# public API


def build_character(convention: str = "mixamo", rest: str = "T", *, name: str | None = None,
                    height: float = 1.75, arm_scale: float = 1.0, leg_scale: float = 1.0,
                    width_scale: float = 1.0, units: str = "m", y_up: bool = False,
                    location=(0.0, 0.0, 0.0), yaw: float = 0.0, prefix: str = "",
                    fingers: bool = True, twist_bones: bool = True, with_mesh: bool = True,
                    resolution: float = 1.0):
    """Build a synthetic humanoid in the current scene; returns (armature object, mesh object or
    None).

    convention: "mixamo" | "ue" | "rigify" (bone names, hierarchy, rolls, weights layout).
    rest: "T" (arms along ±X), "A" (arms 45° down about the forward axis at the shoulder joint) or
    "zero" (every bone along the armature's +Y, heads spaced by the T-pose offsets; no mesh).
    units: "m", or "cm" (bone data 100x larger, object scale 0.01).
    y_up: bone (and mesh) data Y-up with the armature object rotated +90° about X.
    location, yaw: object location (m) and rotation about world Z (radians).
    twist_bones: UE twist bones / Rigify .001 split bones (ignored for Mixamo).
    fingers: all of index, middle, pinky, thumb (False: index only).
    The mesh is parented to the armature (identity parent inverse; its vertex data in the
    armature's data space) and skinned through an Armature modifier.
    """
    import bpy

    if rest not in RESTS:
        raise ValueError(f"unknown rest {rest!r}; expected one of {RESTS}")
    if units not in ("m", "cm"):
        raise ValueError(f"units must be 'm' or 'cm', not {units!r}")
    if rest == "zero" and with_mesh:
        raise ValueError("rest='zero' is only supported with with_mesh=False")

    P, meta = _anatomy(height, arm_scale, leg_scale, width_scale)
    bones, chains, twist = _bones(convention, P, meta, fingers, twist_bones)
    part = _build_mesh(P, meta, bones, chains, twist, fingers, resolution) if with_mesh else None

    if rest == "A":
        rots = {s: _rot_y(s * math.pi / 4) for s in (1, -1)}
        pivots = {1: P["shoulder_L"], -1: P["shoulder_R"]}
        for b in bones:
            if b.side:
                Rm, c = rots[b.side], pivots[b.side]
                b.head = c + Rm @ (b.head - c)
                b.tail = c + Rm @ (b.tail - c)
                if b.hint is not None:
                    b.hint = (b.hint[0], Rm @ b.hint[1])
        if part is not None:
            for i, sd in enumerate(part.side):
                if sd:
                    c = pivots[sd]
                    part.verts[i] = c + (part.verts[i] - c) @ rots[sd].T

    # character space -> armature data space
    scale = 100.0 if units == "cm" else 1.0
    M = (_rot_x(-math.pi / 2) if y_up else np.eye(3)) * scale

    def to_data(p):
        return M @ p

    for b in bones:
        b.head, b.tail = to_data(b.head), to_data(b.tail)
        if b.hint is not None:
            b.hint = (b.hint[0], M @ b.hint[1])
    if rest == "zero":
        by_name = {b.name: b for b in bones}
        t_heads = {b.name: b.head.copy() for b in bones}
        yv = np.array([0.0, 1.0, 0.0])
        for b in bones:  # parents come first
            length = float(np.linalg.norm(b.tail - b.head))
            if b.parent is not None:
                off = float(np.linalg.norm(t_heads[b.name] - t_heads[b.parent]))
                b.head = by_name[b.parent].head + yv * off
            b.tail = b.head + yv * length
            b.hint = None

    name = name or f"{convention}_{rest}"
    arm_data = bpy.data.armatures.new(name)
    arm_obj = bpy.data.objects.new(name, arm_data)
    scene = bpy.context.scene
    scene.collection.objects.link(arm_obj)
    arm_obj.rotation_mode = "XYZ"
    arm_obj.location = tuple(float(c) for c in location)
    arm_obj.rotation_euler = (math.pi / 2 if y_up else 0.0, 0.0, float(yaw))
    s = 0.01 if units == "cm" else 1.0
    arm_obj.scale = (s, s, s)

    view_layer = bpy.context.view_layer
    active = view_layer.objects.active
    if active is not None and active.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for o in list(view_layer.objects):
        if o.select_get():
            o.select_set(False)
    arm_obj.select_set(True)
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        ebs = arm_data.edit_bones
        made = {}
        for b in bones:
            eb = ebs.new(prefix + b.name)
            eb.head = tuple(b.head)
            eb.tail = tuple(b.tail)
            eb.use_deform = b.deform
            eb.roll = 0.0
            if b.hint is not None:
                d = _unit(b.tail - b.head)
                kind, vec = b.hint
                zvec = np.cross(vec, d) if kind == "x" else vec
                zvec = zvec - np.dot(zvec, d) * d
                if np.linalg.norm(zvec) > 1e-6 * np.linalg.norm(vec):
                    eb.align_roll(tuple(_unit(zvec)))
            made[b.name] = eb
        for b in bones:
            if b.parent is not None:
                made[b.name].parent = made[b.parent]
                made[b.name].use_connect = False
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")

    mesh_obj = None
    if part is not None:
        verts = np.vstack([to_data(np.asarray(v).T).T for v in part.verts])
        me = bpy.data.meshes.new(name + "_body")
        me.from_pydata(verts.tolist(), [], part.faces)
        me.update(calc_edges=True)
        if hasattr(me, "shade_smooth"):
            me.shade_smooth()
        mesh_obj = bpy.data.objects.new(name + "_body", me)
        scene.collection.objects.link(mesh_obj)
        mesh_obj.parent = arm_obj
        # merge the per-part weights and write vertex groups
        total = len(verts)
        merged: dict[str, np.ndarray] = {}
        off = 0
        for blk, wdict in zip(part.verts, part.weights):
            n = len(blk)
            for bone, wv in wdict.items():
                if bone not in merged:
                    merged[bone] = np.zeros(total)
                merged[bone][off:off + n] += wv
            off += n
        for bone, wv in merged.items():
            idx = np.nonzero(wv > 1e-6)[0]
            if len(idx) == 0:
                continue
            vg = mesh_obj.vertex_groups.new(name=prefix + bone)
            full = idx[wv[idx] >= 1.0 - 1e-9]
            if len(full):
                vg.add(full.tolist(), 1.0, "REPLACE")
            for i in idx[wv[idx] < 1.0 - 1e-9].tolist():
                vg.add([i], float(wv[i]), "REPLACE")
        mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
        mod.object = arm_obj
        mod.use_vertex_groups = True
        mesh_obj.select_set(True)
    view_layer.objects.active = arm_obj
    return arm_obj, mesh_obj


def world_joint_positions(arm_obj, bone_names, update: bool = True) -> np.ndarray:
    """World positions (metres) of the given pose bones' heads at the current frame, (n, 3)."""
    if update:
        import bpy
        bpy.context.view_layer.update()
    mw = arm_obj.matrix_world
    pb = arm_obj.pose.bones
    return np.array([tuple(mw @ pb[n].head) for n in bone_names], dtype=float).reshape(-1, 3)


def world_tail_positions(arm_obj, bone_names, update: bool = True) -> np.ndarray:
    """World positions (metres) of the given pose bones' tails at the current frame, (n, 3)."""
    if update:
        import bpy
        bpy.context.view_layer.update()
    mw = arm_obj.matrix_world
    pb = arm_obj.pose.bones
    return np.array([tuple(mw @ pb[n].tail) for n in bone_names], dtype=float).reshape(-1, 3)
