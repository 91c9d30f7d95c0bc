"""Tests of the synthetic test-character builder (tests/rigs.py)."""
from __future__ import annotations

import math
import os
import sys
import tempfile
import time

for _var in ("BLENDER_USER_RESOURCES", "XDG_CACHE_HOME"):
    if not os.environ.get(_var):
        os.environ[_var] = tempfile.mkdtemp(prefix="r2et_test_")

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import rigs  # noqa: E402

H = 1.75


@pytest.fixture(autouse=True)
def fresh_scene():
    bpy.ops.wm.read_homefile(use_empty=True)
    yield
    bpy.ops.wm.read_homefile(use_empty=True)


# ------------------------------------------------------------------------------------------
# expected hierarchies, written from the specification (left side; right mirrored)


def _mixamo_expected(fingers=True):
    p = {"Hips": None, "Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Neck": "Spine2",
         "Head": "Neck", "HeadTop_End": "Head"}
    for s in ("Left", "Right"):
        p.update({f"{s}Shoulder": "Spine2", f"{s}Arm": f"{s}Shoulder", f"{s}ForeArm": f"{s}Arm",
                  f"{s}Hand": f"{s}ForeArm", f"{s}UpLeg": "Hips", f"{s}Leg": f"{s}UpLeg",
                  f"{s}Foot": f"{s}Leg", f"{s}ToeBase": f"{s}Foot",
                  f"{s}Toe_End": f"{s}ToeBase"})
        for f in (("Index", "Middle", "Pinky", "Thumb") if fingers else ("Index",)):
            p[f"{s}Hand{f}1"] = f"{s}Hand"
            p[f"{s}Hand{f}2"] = f"{s}Hand{f}1"
    return p


def _ue_expected(fingers=True, twist=True):
    p = {"root": None, "pelvis": "root", "spine_01": "pelvis", "spine_02": "spine_01",
         "spine_03": "spine_02", "neck_01": "spine_03", "head": "neck_01"}
    for s in ("_l", "_r"):
        p.update({"clavicle" + s: "spine_03", "upperarm" + s: "clavicle" + s,
                  "lowerarm" + s: "upperarm" + s, "hand" + s: "lowerarm" + s,
                  "thigh" + s: "pelvis", "calf" + s: "thigh" + s, "foot" + s: "calf" + s,
                  "ball" + s: "foot" + s})
        for f in (("index", "middle", "pinky", "thumb") if fingers else ("index",)):
            p[f"{f}_01{s}"] = "hand" + s
            p[f"{f}_02{s}"] = f"{f}_01{s}"
        if twist:
            for limb in ("upperarm", "lowerarm", "thigh", "calf"):
                p[f"{limb}_twist_01{s}"] = limb + s
    return p


def _rigify_expected(fingers=True):
    sp = ["DEF-spine"] + [f"DEF-spine.{i:03d}" for i in range(1, 7)]
    p = {sp[0]: None}
    for a, b in zip(sp, sp[1:]):
        p[b] = a
    for s in (".L", ".R"):
        p.update({
            "DEF-shoulder" + s: "DEF-spine.003", "DEF-upper_arm" + s: "DEF-shoulder" + s,
            f"DEF-upper_arm{s}.001": "DEF-upper_arm" + s,
            "DEF-forearm" + s: f"DEF-upper_arm{s}.001",
            f"DEF-forearm{s}.001": "DEF-forearm" + s, "DEF-hand" + s: f"DEF-forearm{s}.001",
            "DEF-thigh" + s: "DEF-spine", f"DEF-thigh{s}.001": "DEF-thigh" + s,
            "DEF-shin" + s: f"DEF-thigh{s}.001", f"DEF-shin{s}.001": "DEF-shin" + s,
            "DEF-foot" + s: f"DEF-shin{s}.001", "DEF-toe" + s: "DEF-foot" + s,
        })
        for f in (("f_index", "f_middle", "f_pinky", "thumb") if fingers else ("f_index",)):
            p[f"DEF-{f}.01{s}"] = "DEF-hand" + s
            p[f"DEF-{f}.02{s}"] = f"DEF-{f}.01{s}"
    return p


def _parents(arm, deform_only):
    return {b.name: (b.parent.name if b.parent else None)
            for b in arm.data.bones if b.use_deform or not deform_only}


def test_hierarchy_mixamo():
    arm, _ = rigs.build_character("mixamo", with_mesh=False)
    assert _parents(arm, False) == _mixamo_expected()


def test_hierarchy_mixamo_prefix_and_no_fingers():
    arm, mesh = rigs.build_character("mixamo", prefix="mixamorig:", fingers=False)
    exp = {"mixamorig:" + k: (None if v is None else "mixamorig:" + v)
           for k, v in _mixamo_expected(fingers=False).items()}
    assert _parents(arm, False) == exp
    names = {b.name for b in arm.data.bones}
    assert all(vg.name in names for vg in mesh.vertex_groups)
    assert "mixamorig:LeftHand" in mesh.vertex_groups


def test_hierarchy_ue():
    arm, mesh = rigs.build_character("ue")
    assert _parents(arm, False) == _ue_expected()
    root = arm.data.bones["root"]
    assert np.allclose(root.head_local, 0.0)
    assert "root" not in mesh.vertex_groups  # unweighted
    arm2, _ = rigs.build_character("ue", fingers=False, twist_bones=False, with_mesh=False)
    assert _parents(arm2, False) == _ue_expected(fingers=False, twist=False)


def test_hierarchy_rigify():
    arm, _ = rigs.build_character("rigify", with_mesh=False)
    assert _parents(arm, True) == _rigify_expected()
    controls = {b.name for b in arm.data.bones if not b.use_deform}
    assert {"torso", "hand_ik.L", "hand_ik.R"} <= controls
    assert all(not n.startswith("DEF-") for n in controls)
    # DEF-spine points up; the upper arm halves span shoulder -> elbow
    bones = arm.data.bones
    d = np.array(bones["DEF-spine"].tail_local) - np.array(bones["DEF-spine"].head_local)
    assert d[2] > 0.9 * np.linalg.norm(d)
    assert np.allclose(bones["DEF-upper_arm.L"].tail_local, bones["DEF-upper_arm.L.001"].head_local)
    assert np.allclose(bones["DEF-upper_arm.L.001"].tail_local, bones["DEF-forearm.L"].head_local)


# ------------------------------------------------------------------------------------------
# placement


def _mesh_world_coords(mesh, evaluated=True):
    if evaluated:
        dg = bpy.context.evaluated_depsgraph_get()
        ev = mesh.evaluated_get(dg)
        me = ev.to_mesh()
    else:
        bpy.context.view_layer.update()  # matrix_world of new objects
        ev, me = None, mesh.data
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    if ev is not None:
        ev.to_mesh_clear()
    mw = np.array(mesh.matrix_world)
    return co @ mw[:3, :3].T + mw[:3, 3]


def _names(conv, prefix=""):
    return {k: prefix + v for k, v in rigs.CANONICAL_NAMES[conv].items()}


def _head_top(arm, conv, prefix=""):
    bone, which = rigs.HEAD_TOP[conv]
    f = rigs.world_joint_positions if which == "head" else rigs.world_tail_positions
    return f(arm, [prefix + bone])[0]


SPACES = [("m", False), ("cm", False), ("m", True), ("cm", True)]


@pytest.mark.parametrize("units,y_up", SPACES)
@pytest.mark.parametrize("rest", ["T", "A"])
@pytest.mark.parametrize("conv", rigs.CONVENTIONS)
def test_placement(conv, rest, units, y_up):
    arm, mesh = rigs.build_character(conv, rest, units=units, y_up=y_up)
    if units == "cm":
        assert np.allclose(arm.scale, 0.01)
        assert arm.data.bones[0].length > 1.0  # bone data in centimetres
    if y_up:
        assert arm.rotation_euler[0] == pytest.approx(math.pi / 2)
    n = _names(conv)
    joints = ["Hips", "LeftArm", "LeftHand", "RightArm", "RightHand", "LeftUpLeg", "RightUpLeg",
              "LeftFoot", "LeftToeBase", "RightToeBase", "Head"]
    P = dict(zip(joints, rigs.world_joint_positions(arm, [n[j] for j in joints])))
    tol = 0.01
    assert _head_top(arm, conv)[2] == pytest.approx(H, abs=tol)
    assert P["Hips"][2] == pytest.approx(0.53 * H, abs=0.03 * H)
    assert P["Head"][2] > P["LeftArm"][2] > P["Hips"][2]
    # left at +x
    for j in ("LeftArm", "LeftHand", "LeftUpLeg"):
        assert P[j][0] > 0.02
    for j in ("RightArm", "RightHand", "RightUpLeg"):
        assert P[j][0] < -0.02
    assert np.linalg.norm(P["LeftArm"] - P["RightArm"]) == pytest.approx(0.23 * H, rel=0.15)
    # feet on the floor, pointing forward (-y)
    for j in ("LeftToeBase", "RightToeBase"):
        assert 0.0 <= P[j][2] < 0.03
    assert P["LeftToeBase"][1] < P["LeftFoot"][1] - 0.05
    assert P["LeftFoot"][2] < 0.12
    for side in ("Left", "Right"):
        v = P[side + "Hand"] - P[side + "Arm"]
        horiz = math.hypot(v[0], v[1])
        if rest == "T":
            assert abs(v[2]) < tol
            assert abs(v[1]) < tol
        else:
            assert v[2] < 0
            assert math.degrees(math.atan2(-v[2], horiz)) == pytest.approx(45.0, abs=1.0)
        assert abs(v[0]) > 0.3
    # mesh: same world place, height, everything weighted
    co = _mesh_world_coords(mesh)
    lo, hi = co.min(0), co.max(0)
    assert lo[2] == pytest.approx(0.0, abs=tol)
    assert hi[2] == pytest.approx(H, abs=tol)
    if rest == "T":
        assert hi[0] - lo[0] == pytest.approx(H, rel=0.05)  # arm span
    assert lo[1] > -0.3 and hi[1] < 0.3
    assert 1000 < len(co) < 10000


@pytest.mark.parametrize("conv", rigs.CONVENTIONS)
def test_same_joints_across_conventions_and_spaces(conv):
    """All conventions share one anatomy: canonical joints coincide in world space."""
    ref_arm, _ = rigs.build_character("mixamo", with_mesh=False, name="ref")
    arm, _ = rigs.build_character(conv, units="cm", y_up=True, with_mesh=False)
    canon = list(rigs.CANONICAL_NAMES["mixamo"])
    a = rigs.world_joint_positions(ref_arm, [_names("mixamo")[j] for j in canon])
    b = rigs.world_joint_positions(arm, [_names(conv)[j] for j in canon])
    assert np.allclose(a, b, atol=1e-4)


def test_location_and_yaw():
    arm, mesh = rigs.build_character("ue", units="cm", y_up=True, location=(1.0, 2.0, 0.0),
                                     yaw=math.pi / 2)
    n = _names("ue")
    hips, larm, toe, foot = rigs.world_joint_positions(
        arm, [n["Hips"], n["LeftArm"], n["LeftToeBase"], n["LeftFoot"]])
    assert hips[:2] == pytest.approx([1.0, 2.0], abs=0.02)
    # yaw 90 deg: the left side (+x) turns to +y, the front (-y) to +x
    assert larm[1] - 2.0 > 0.15
    assert toe[0] - foot[0] > 0.05
    co = _mesh_world_coords(mesh)
    assert co.min(0)[2] == pytest.approx(0.0, abs=0.01)
    assert co.mean(0)[:2] == pytest.approx([1.0, 2.0], abs=0.05)


@pytest.mark.parametrize("kw", [dict(leg_scale=1.3), dict(arm_scale=0.9, width_scale=1.3),
                                dict(height=1.2, leg_scale=0.8, width_scale=0.8)])
def test_proportions(kw):
    h = kw.get("height", H)
    arm, mesh = rigs.build_character("mixamo", **kw)
    n = _names("mixamo")
    assert _head_top(arm, "mixamo")[2] == pytest.approx(h, abs=0.01)
    co = _mesh_world_coords(mesh)
    assert co.max(0)[2] == pytest.approx(h, abs=0.01)
    assert co.max(0)[0] - co.min(0)[0] == pytest.approx(h * kw.get("arm_scale", 1.0), rel=0.05)
    la, ra = rigs.world_joint_positions(arm, [n["LeftArm"], n["RightArm"]])
    assert la[0] - ra[0] == pytest.approx(0.23 * h * kw.get("width_scale", 1.0), rel=0.05)
    ref, _ = rigs.build_character("mixamo", height=h, with_mesh=False, name="ref")

    def leg_to_torso(a):  # leg length relative to the hips -> head length
        p = rigs.world_joint_positions(a, [n["LeftUpLeg"], n["LeftFoot"], n["Hips"], n["Head"]])
        return np.linalg.norm(p[0] - p[1]) / np.linalg.norm(p[2] - p[3])

    ratio = leg_to_torso(arm) / leg_to_torso(ref)
    assert ratio == pytest.approx(kw.get("leg_scale", 1.0), rel=0.02)


def test_zero_rest():
    arm, mesh = rigs.build_character("mixamo", "zero", with_mesh=False, units="cm")
    assert mesh is None
    ref, _ = rigs.build_character("mixamo", "T", with_mesh=False, units="cm", name="ref")
    for b in arm.data.bones:
        d = np.array(b.tail_local) - np.array(b.head_local)
        assert d[1] > 0.999 * np.linalg.norm(d) > 0
        if b.parent is not None:
            off = np.array(b.head_local) - np.array(b.parent.head_local)
            r = ref.data.bones[b.name]
            off_t = np.array(r.head_local) - np.array(r.parent.head_local)
            assert np.allclose(off[[0, 2]], 0.0, atol=1e-4)
            assert off[1] == pytest.approx(np.linalg.norm(off_t), abs=1e-3)
    with pytest.raises(ValueError):
        rigs.build_character("mixamo", "zero", with_mesh=True)


def test_rolls_differ_between_conventions():
    """Bone local axes differ between conventions (world X axis of the left upper arm)."""
    axes = {}
    for conv in rigs.CONVENTIONS:
        arm, _ = rigs.build_character(conv, with_mesh=False, name=conv)
        b = arm.data.bones[rigs.CANONICAL_NAMES[conv]["LeftArm"]]
        m = np.array(arm.matrix_world)[:3, :3] @ np.array(b.matrix_local)[:3, :3]
        axes[conv] = m[:, 0] / np.linalg.norm(m[:, 0])
        assert m[:, 1] @ np.array([1.0, 0, 0]) > 0.99  # bone points along the arm
    convs = list(axes)
    for i in range(len(convs)):
        for j in range(i + 1, len(convs)):
            assert axes[convs[i]] @ axes[convs[j]] < 0.9, (convs[i], convs[j])


# ------------------------------------------------------------------------------------------
# skinning


def _weights(mesh):
    names = [vg.name for vg in mesh.vertex_groups]
    W = np.zeros((len(mesh.data.vertices), len(names)))
    for v in mesh.data.vertices:
        for g in v.groups:
            W[v.index, g.group] = g.weight
    return names, W


@pytest.mark.parametrize("conv", rigs.CONVENTIONS)
def test_weights(conv):
    arm, mesh = rigs.build_character(conv, units="cm")
    names, W = _weights(mesh)
    deform = {b.name for b in arm.data.bones if b.use_deform}
    assert set(names) <= deform
    s = W.sum(1)
    assert (s > 0).all()
    assert np.allclose(s, 1.0, atol=1e-4)
    assert mesh.parent == arm
    mods = [m for m in mesh.modifiers if m.type == "ARMATURE"]
    assert len(mods) == 1 and mods[0].object == arm
    dominant = {names[i] for i in W.argmax(1)}
    if conv == "ue":  # twist bones carry weight, and dominate somewhere
        assert {"upperarm_twist_01_l", "lowerarm_twist_01_r", "thigh_twist_01_l",
                "calf_twist_01_r"} <= dominant
    if conv == "rigify":
        assert {"DEF-upper_arm.L.001", "DEF-forearm.R.001", "DEF-thigh.L.001"} <= dominant


@pytest.mark.parametrize("conv,units,y_up,rest", [("mixamo", "cm", True, "T"),
                                                  ("ue", "m", False, "A"),
                                                  ("rigify", "cm", False, "T")])
def test_armature_modifier_deforms(conv, units, y_up, rest):
    arm, mesh = rigs.build_character(conv, rest, units=units, y_up=y_up, location=(0.5, 0, 0),
                                     yaw=0.3)
    n = _names(conv)
    rest_co = _mesh_world_coords(mesh)
    assert np.allclose(rest_co, _mesh_world_coords(mesh, evaluated=False), atol=1e-5)
    names, W = _weights(mesh)
    hand_vert = int(np.argmax(W[:, names.index(n["LeftHand"])]))
    head_verts = W[:, names.index(n["Head"])] > 0.99
    assert head_verts.any()
    assert W[hand_vert, names.index(n["LeftHand"])] == pytest.approx(1.0)

    pb = arm.pose.bones[n["LeftForeArm"]]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    co = _mesh_world_coords(mesh)
    moved = np.linalg.norm(co - rest_co, axis=1)
    assert moved[hand_vert] > 0.1
    assert moved[head_verts].max() < 1e-5
    # a rigid hand vertex follows the hand bone exactly
    hb = arm.pose.bones[n["LeftHand"]]
    mw = np.array(arm.matrix_world)
    M = mw @ np.array(hb.matrix) @ np.linalg.inv(np.array(hb.bone.matrix_local)) @ np.linalg.inv(mw)
    expected = M[:3, :3] @ rest_co[hand_vert] + M[:3, 3]
    assert np.allclose(co[hand_vert], expected, atol=1e-4)


def test_deterministic_and_fast():
    t = time.perf_counter()
    a1, m1 = rigs.build_character("rigify", "A", units="cm", y_up=True, name="one")
    dt = time.perf_counter() - t
    a2, m2 = rigs.build_character("rigify", "A", units="cm", y_up=True, name="two")
    c1 = _mesh_world_coords(m1, evaluated=False)
    c2 = _mesh_world_coords(m2, evaluated=False)
    assert np.array_equal(c1, c2)
    h1 = [tuple(b.head_local) + tuple(b.tail_local) + (b.name,) for b in a1.data.bones]
    h2 = [tuple(b.head_local) + tuple(b.tail_local) + (b.name,) for b in a2.data.bones]
    assert h1 == h2
    assert dt < 0.3
    assert bpy.context.mode == "OBJECT"
    assert a1.name in bpy.context.scene.collection.objects
    assert m1.name in bpy.context.scene.collection.objects
    assert a1.animation_data is None
