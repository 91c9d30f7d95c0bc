"""Bone mapping: presets, generic fallback, validation, overrides, files, extra bones."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from r2et_blender.core import mapping as mapping_module
from r2et_blender.core.errors import MappingError
from r2et_blender.core.mapping import (
    BoneMapping,
    detect_mapping,
    list_presets,
    load_preset,
    match_extra_bones,
    validate_mapping,
)
from r2et_blender.core.bone_names import normalize_name
from r2et_blender.core.skeleton import JOINTS, OPTIONAL_JOINTS, REQUIRED_JOINTS

DATA = Path(__file__).parent / "data" / "bone_lists"


def bones(name: str) -> list[tuple[str, str | None]]:
    return [tuple(b) for b in json.loads((DATA / f"{name}.json").read_text())]


def limbs(table: dict[str, str], left: str, right: str) -> dict[str, str]:
    """Expand {'UpLeg': 'thigh_{s}', ...} into LeftUpLeg/RightUpLeg entries."""
    out = {}
    for part, fmt in table.items():
        out[f"Left{part}"] = fmt.format(s=left)
        out[f"Right{part}"] = fmt.format(s=right)
    return out


def mixamo_expected(prefix: str) -> dict[str, str]:
    return {j: prefix + j for j in JOINTS}


UE_LIMBS = limbs({"UpLeg": "thigh_{s}", "Leg": "calf_{s}", "Foot": "foot_{s}", "ToeBase": "ball_{s}",
                  "Shoulder": "clavicle_{s}", "Arm": "upperarm_{s}", "ForeArm": "lowerarm_{s}",
                  "Hand": "hand_{s}"}, "l", "r")
VROID_LIMBS = limbs({"UpLeg": "J_Bip_{s}_UpperLeg", "Leg": "J_Bip_{s}_LowerLeg", "Foot": "J_Bip_{s}_Foot",
                     "ToeBase": "J_Bip_{s}_ToeBase", "Shoulder": "J_Bip_{s}_Shoulder",
                     "Arm": "J_Bip_{s}_UpperArm", "ForeArm": "J_Bip_{s}_LowerArm", "Hand": "J_Bip_{s}_Hand"},
                    "L", "R")
SMPL_LOWER = {"Hips": "pelvis", "Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3", "Neck": "neck",
              "Head": "head",
              **limbs({"UpLeg": "{s}_hip", "Leg": "{s}_knee", "Foot": "{s}_ankle", "ToeBase": "{s}_foot",
                       "Shoulder": "{s}_collar", "Arm": "{s}_shoulder", "ForeArm": "{s}_elbow",
                       "Hand": "{s}_wrist"}, "left", "right")}


def smpl_capitalized(pre: str) -> dict[str, str]:
    return {"Hips": pre + "Pelvis", "Spine": pre + "Spine1", "Spine1": pre + "Spine2", "Spine2": pre + "Spine3",
            "Neck": pre + "Neck", "Head": pre + "Head",
            **limbs({"UpLeg": pre + "{s}_Hip", "Leg": pre + "{s}_Knee", "Foot": pre + "{s}_Ankle",
                     "ToeBase": pre + "{s}_Foot", "Shoulder": pre + "{s}_Collar", "Arm": pre + "{s}_Shoulder",
                     "ForeArm": pre + "{s}_Elbow", "Hand": pre + "{s}_Wrist"}, "L", "R")}


EXPECTED: dict[str, tuple[str | None, dict[str, str]]] = {
    "mixamo_mixamorig": ("mixamo", mixamo_expected("mixamorig:")),
    "mixamo_mixamorig1": ("mixamo", mixamo_expected("mixamorig1:")),
    "mixamo_noprefix": ("mixamo", mixamo_expected("")),
    "bandai_namco": ("bandai_namco", {
        "Hips": "Hips", "Spine": "Spine", "Spine2": "Chest", "Neck": "Neck", "Head": "Head",
        **limbs({"UpLeg": "UpperLeg_{s}", "Leg": "LowerLeg_{s}", "Foot": "Foot_{s}", "ToeBase": "Toes_{s}",
                 "Shoulder": "Shoulder_{s}", "Arm": "UpperArm_{s}", "ForeArm": "LowerArm_{s}",
                 "Hand": "Hand_{s}"}, "L", "R")}),
    "reallusion_cc": ("reallusion_cc", {
        "Hips": "CC_Base_Hip", "Spine": "CC_Base_Waist", "Spine1": "CC_Base_Spine01",
        "Spine2": "CC_Base_Spine02", "Neck": "CC_Base_NeckTwist01", "Head": "CC_Base_Head",
        **limbs({"UpLeg": "CC_Base_{s}_Thigh", "Leg": "CC_Base_{s}_Calf", "Foot": "CC_Base_{s}_Foot",
                 "ToeBase": "CC_Base_{s}_ToeBase", "Shoulder": "CC_Base_{s}_Clavicle",
                 "Arm": "CC_Base_{s}_Upperarm", "ForeArm": "CC_Base_{s}_Forearm", "Hand": "CC_Base_{s}_Hand"},
                "L", "R")}),
    "rigify": ("rigify", {
        "Hips": "DEF-spine", "Spine": "DEF-spine.001", "Spine1": "DEF-spine.002", "Spine2": "DEF-spine.003",
        "Neck": "DEF-spine.004", "Head": "DEF-spine.006",
        **limbs({"UpLeg": "DEF-thigh.{s}", "Leg": "DEF-shin.{s}", "Foot": "DEF-foot.{s}", "ToeBase": "DEF-toe.{s}",
                 "Shoulder": "DEF-shoulder.{s}", "Arm": "DEF-upper_arm.{s}", "ForeArm": "DEF-forearm.{s}",
                 "Hand": "DEF-hand.{s}"}, "L", "R")}),
    "rigify_metarig": ("rigify_metarig", {
        "Hips": "spine", "Spine": "spine.001", "Spine1": "spine.002", "Spine2": "spine.003",
        "Neck": "spine.004", "Head": "spine.006",
        **limbs({"UpLeg": "thigh.{s}", "Leg": "shin.{s}", "Foot": "foot.{s}", "ToeBase": "toe.{s}",
                 "Shoulder": "shoulder.{s}", "Arm": "upper_arm.{s}", "ForeArm": "forearm.{s}", "Hand": "hand.{s}"},
                "L", "R")}),
    "unreal_ue4": ("unreal", {"Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_03",
                              "Neck": "neck_01", "Head": "head", **UE_LIMBS}),
    "unreal_ue5": ("unreal", {"Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_03", "Spine2": "spine_05",
                              "Neck": "neck_01", "Head": "head", **UE_LIMBS}),
    "smpl": ("smpl", SMPL_LOWER),
    "smpl_capitalized": ("smpl", smpl_capitalized("")),
    "smpl_m_avg": ("smpl", smpl_capitalized("m_avg_")),
    "vroid": ("vroid", {"Hips": "J_Bip_C_Hips", "Spine": "J_Bip_C_Spine", "Spine1": "J_Bip_C_Chest",
                        "Spine2": "J_Bip_C_UpperChest", "Neck": "J_Bip_C_Neck", "Head": "J_Bip_C_Head",
                        **VROID_LIMBS}),
    "vroid_no_upperchest": ("vroid", {"Hips": "J_Bip_C_Hips", "Spine": "J_Bip_C_Spine", "Spine2": "J_Bip_C_Chest",
                                      "Neck": "J_Bip_C_Neck", "Head": "J_Bip_C_Head", **VROID_LIMBS}),
    "vrm_humanoid": ("vroid", {
        "Hips": "hips", "Spine": "spine", "Spine1": "chest", "Spine2": "upperChest", "Neck": "neck", "Head": "head",
        **limbs({"UpLeg": "{s}UpperLeg", "Leg": "{s}LowerLeg", "Foot": "{s}Foot", "ToeBase": "{s}Toes",
                 "Shoulder": "{s}Shoulder", "Arm": "{s}UpperArm", "ForeArm": "{s}LowerArm", "Hand": "{s}Hand"},
                "left", "right")}),
    # Generic fallback (no preset).
    "biped_3dsmax": (None, {
        "Hips": "Bip01 Pelvis", "Spine": "Bip01 Spine", "Spine2": "Bip01 Spine1", "Neck": "Bip01 Neck",
        "Head": "Bip01 Head",
        **limbs({"UpLeg": "Bip01 {s} Thigh", "Leg": "Bip01 {s} Calf", "Foot": "Bip01 {s} Foot",
                 "ToeBase": "Bip01 {s} Toe0", "Shoulder": "Bip01 {s} Clavicle", "Arm": "Bip01 {s} UpperArm",
                 "ForeArm": "Bip01 {s} Forearm", "Hand": "Bip01 {s} Hand"}, "L", "R")}),
    "deepmimic_style": (None, {
        "Hips": "Hips", "Spine": "Spine", "Spine2": "Chest", "Neck": "Neck", "Head": "Head",
        **limbs({"UpLeg": "{s}Hip", "Leg": "{s}Knee", "Foot": "{s}Ankle", "Arm": "{s}Shoulder",
                 "ForeArm": "{s}Elbow", "Hand": "{s}Wrist"}, "Left", "Right")}),
}


# --------------------------------------------------------------------------------------------------
# Presets and real bone lists


def test_bone_lists_are_well_formed():
    files = sorted(p.stem for p in DATA.glob("*.json"))
    assert set(EXPECTED) <= set(files)
    for name in files:
        seen = set()
        for bone, parent in bones(name):
            assert parent is None or parent in seen, (name, bone)  # hierarchy order
            seen.add(bone)


def test_presets_ship_inside_the_package():
    names = list_presets()
    assert {"mixamo", "bandai_namco", "reallusion_cc", "rigify", "rigify_metarig", "unreal", "smpl",
            "vroid"} <= set(names)
    assert mapping_module.PRESET_DIR == Path(mapping_module.__file__).resolve().parent / "presets"
    for name in names:
        data = load_preset(name)
        assert set(data["joints"]) == set(JOINTS), name
        assert isinstance(data["label"], str)
    # every preset is exercised by at least one bone list
    assert {p for p, _ in EXPECTED.values() if p} == set(names)


def test_load_preset_returns_a_fresh_copy_and_rejects_unknown_names():
    load_preset("mixamo")["joints"]["Hips"].append("junk")
    assert load_preset("mixamo")["joints"]["Hips"] == ["Hips"]
    with pytest.raises(MappingError, match="Unknown bone mapping preset 'nope'.*mixamo"):
        load_preset("nope")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_detect_full_mapping(name):
    preset, expected = EXPECTED[name]
    m = detect_mapping(bones(name))
    assert m.preset == preset
    assert m.joints == expected
    assert m.missing() == [j for j in JOINTS if j not in expected]
    assert set(m.missing()) <= OPTIONAL_JOINTS
    validate_mapping(m, bones(name))


@pytest.mark.parametrize("name", sorted(n for n, (p, _) in EXPECTED.items() if p))
def test_forcing_the_matching_preset_gives_the_same_result(name):
    preset, expected = EXPECTED[name]
    assert detect_mapping(bones(name), preset=preset).joints == expected


def test_forcing_a_wrong_preset_fails_clearly():
    with pytest.raises(MappingError, match=r"with preset 'unreal': missing Hips, Spine"):
        detect_mapping(bones("mixamo_mixamorig"), preset="unreal")
    with pytest.raises(MappingError, match="Unknown bone mapping preset"):
        detect_mapping(bones("mixamo_mixamorig"), preset="no_such_preset")


def test_mixamo_prefix_variants_and_armature_prefix():
    base = bones("mixamo_noprefix")
    for prefix in ("mixamorig:", "mixamorig1:", "mixamorig12:", "Armature|", "Armature|mixamorig:"):
        renamed = [(prefix + b, None if p is None else prefix + p) for b, p in base]
        m = detect_mapping(renamed)
        assert m.preset == "mixamo"
        assert m.joints == mixamo_expected(prefix)


def test_case_insensitive_matching():
    lowered = [(b.lower(), p and p.lower()) for b, p in bones("unreal_ue4")]
    upper = [(b.upper(), p and p.upper()) for b, p in bones("unreal_ue4")]
    assert detect_mapping(lowered).joints == EXPECTED["unreal_ue4"][1]
    assert detect_mapping(upper).joints == {j: b.upper() for j, b in EXPECTED["unreal_ue4"][1].items()}


def test_ue4_vs_ue5_spine():
    ue4 = detect_mapping(bones("unreal_ue4"))
    ue5 = detect_mapping(bones("unreal_ue5"))
    assert (ue4.bone("Spine"), ue4.bone("Spine1"), ue4.bone("Spine2")) == ("spine_01", "spine_02", "spine_03")
    assert (ue5.bone("Spine"), ue5.bone("Spine1"), ue5.bone("Spine2")) == ("spine_01", "spine_03", "spine_05")
    assert ue5.bone("Neck") == "neck_01"  # neck_02 stays unmapped between Neck and Head


def test_vroid_with_and_without_upper_chest():
    with_uc = detect_mapping(bones("vroid"))
    without = detect_mapping(bones("vroid_no_upperchest"))
    assert (with_uc.bone("Spine1"), with_uc.bone("Spine2")) == ("J_Bip_C_Chest", "J_Bip_C_UpperChest")
    assert without.bone("Spine1") is None and without.bone("Spine2") == "J_Bip_C_Chest"
    assert without.missing() == ["Spine1"]


def test_smpl_vs_unreal_disambiguation():
    """Both conventions have a 'pelvis' and a 'head'; the best-scoring preset must win."""
    smpl, ue = detect_mapping(bones("smpl")), detect_mapping(bones("unreal_ue4"))
    assert (smpl.preset, ue.preset) == ("smpl", "unreal")
    assert smpl.bone("Hips") == ue.bone("Hips") == "pelvis"
    assert smpl.bone("LeftArm") == "left_shoulder"  # SMPL's shoulder is the upper arm
    assert smpl.bone("LeftShoulder") == "left_collar"
    assert smpl.bone("LeftToeBase") == "left_foot"


def test_rigify_picks_deform_bones():
    m = detect_mapping(bones("rigify"))
    assert all(b.startswith("DEF-") for b in m.joints.values())
    names = {b for b, _ in bones("rigify")}
    assert {"torso", "hips", "chest", "upper_arm_ik.L", "ORG-upper_arm.L", "MCH-forearm_ik.L", "shoulder.L"} <= names


def test_cc_legs_hang_below_the_unmapped_pelvis():
    m = detect_mapping(bones("reallusion_cc"))
    parents = dict(bones("reallusion_cc"))
    assert parents[m.bone("LeftUpLeg")] == "CC_Base_Pelvis"
    assert "CC_Base_Pelvis" not in m.joints.values()
    assert m.bone("Neck") == "CC_Base_NeckTwist01"  # CC's neck bone carries "Twist" in its name
    assert not any("Twist" in b or "Share" in b for j, b in m.joints.items() if j != "Neck")


# --------------------------------------------------------------------------------------------------
# Generic fallback


def test_biped_uses_the_generic_fallback():
    m = detect_mapping(bones("biped_3dsmax"))
    assert m.preset is None
    assert m.bone("LeftArm") == "Bip01 L UpperArm"
    assert m.bone("LeftToeBase") == "Bip01 L Toe0"  # not the Toe0Nub end bone
    assert m.bone("Head") == "Bip01 Head"  # not HeadNub


def test_deepmimic_shoulder_is_the_upper_arm():
    """No clavicles: the 'Shoulder' bone has only Elbow > Wrist below it, so it is the upper arm."""
    m = detect_mapping(bones("deepmimic_style"))
    for side in ("Left", "Right"):
        assert m.bone(f"{side}Arm") == f"{side}Shoulder"
        assert m.bone(f"{side}ForeArm") == f"{side}Elbow"
        assert m.bone(f"{side}Hand") == f"{side}Wrist"
        assert m.bone(f"{side}Shoulder") is None
    assert {"LeftShoulder", "RightShoulder"} <= set(m.missing())


def test_deepmimic_humanoid3d_as_is_maps():
    """The raw 15-joint skeleton has one spine joint and no head bone (issue #17): the one spine
    bone is Spine (it carries the spine's rotation; Spine1 and Spine2 stay identity) and the top
    of the torso chain, its 'neck', is the head."""
    m = detect_mapping(bones("deepmimic_humanoid3d"))
    assert m.bone("Hips") == "root" and m.bone("Spine") == "chest" and m.bone("Head") == "neck"
    assert {"Spine1", "Spine2", "Neck", "LeftShoulder", "RightShoulder"} <= set(m.missing())


@pytest.mark.parametrize("name", ["mixamo_mixamorig", "unreal_ue4", "unreal_ue5", "vroid", "vroid_no_upperchest",
                                  "vrm_humanoid", "bandai_namco", "smpl", "smpl_capitalized"])
def test_generic_fallback_agrees_with_presets(name):
    """The token + hierarchy fallback alone reproduces the preset mapping on these conventions."""
    assert mapping_module._generic_mapping(bones(name)) == EXPECTED[name][1]


def test_generic_fallback_on_an_unseen_naming():
    """Invented names: 'Char_L_UpperArm' style, a split upper arm, twist bones and fingers."""
    rig = [("Char_Root", None), ("Char_Pelvis", "Char_Root"), ("Char_Spine_A", "Char_Pelvis"),
           ("Char_Spine_B", "Char_Spine_A"), ("Char_Spine_C", "Char_Spine_B"), ("Char_Neck", "Char_Spine_C"),
           ("Char_Head", "Char_Neck"), ("Char_Head_End", "Char_Head")]
    for s in ("L", "R"):
        rig += [(f"Char_{s}_Collarbone", "Char_Spine_C"), (f"Char_{s}_UpperArm", f"Char_{s}_Collarbone"),
                (f"Char_{s}_UpperArm_01", f"Char_{s}_UpperArm"), (f"Char_{s}_ArmTwist", f"Char_{s}_UpperArm"),
                (f"Char_{s}_Elbow", f"Char_{s}_UpperArm_01"), (f"Char_{s}_Wrist", f"Char_{s}_Elbow"),
                (f"Char_{s}_Finger_1", f"Char_{s}_Wrist"),
                (f"Char_{s}_Thigh", "Char_Pelvis"), (f"Char_{s}_Shin", f"Char_{s}_Thigh"),
                (f"Char_{s}_Ankle", f"Char_{s}_Shin"), (f"Char_{s}_Toe", f"Char_{s}_Ankle"),
                (f"Char_{s}_Toe_End", f"Char_{s}_Toe")]
    m = detect_mapping(rig)
    assert m.preset is None
    assert m.joints == {
        "Hips": "Char_Pelvis", "Spine": "Char_Spine_A", "Spine1": "Char_Spine_B", "Spine2": "Char_Spine_C",
        "Neck": "Char_Neck", "Head": "Char_Head",
        **limbs({"UpLeg": "Char_{s}_Thigh", "Leg": "Char_{s}_Shin", "Foot": "Char_{s}_Ankle",
                 "ToeBase": "Char_{s}_Toe", "Shoulder": "Char_{s}_Collarbone", "Arm": "Char_{s}_UpperArm",
                 "ForeArm": "Char_{s}_Elbow", "Hand": "Char_{s}_Wrist"}, "L", "R")}


# --------------------------------------------------------------------------------------------------
# Errors


def test_missing_joints_error_names_joints_and_bones():
    rig = [(b, p) for b, p in bones("mixamo_mixamorig")
           if not b.startswith(("mixamorig:LeftForeArm", "mixamorig:LeftHand"))]
    with pytest.raises(MappingError) as e:
        detect_mapping(rig)
    msg = str(e.value)
    assert msg.startswith("Cannot map rig: missing LeftForeArm, LeftHand (bones seen: mixamorig:Hips, ")
    assert "more)" in msg and len(msg) < 500  # the bone list is shortened


def test_non_humanoid_fails():
    with pytest.raises(MappingError) as e:
        detect_mapping(bones("tail_rig"))
    msg = str(e.value)
    assert msg.startswith("Cannot map rig: missing ")
    assert all(j in msg for j in REQUIRED_JOINTS)
    assert "(bones seen: tail, tail.001, tail.002, tail.003)" in msg


def test_empty_and_malformed_bone_lists():
    with pytest.raises(MappingError, match="missing Hips.*no bones"):
        detect_mapping([])
    with pytest.raises(MappingError, match="appears twice"):
        detect_mapping([("a", None), ("a", None)])
    with pytest.raises(MappingError, match="parent loop"):
        detect_mapping([("a", "b"), ("b", "a")])
    with pytest.raises(MappingError, match="Bad bone list entry"):
        detect_mapping([("a", None, "extra")])


# --------------------------------------------------------------------------------------------------
# Validation


def test_validate_rejects_broken_hierarchy():
    rig = bones("mixamo_mixamorig")
    joints = dict(mixamo_expected("mixamorig:"))
    joints["LeftArm"], joints["LeftForeArm"] = joints["LeftForeArm"], joints["LeftArm"]
    with pytest.raises(MappingError, match="LeftForeArm bone 'mixamorig:LeftArm' is not below LeftArm"):
        validate_mapping(BoneMapping(joints), rig)


def test_validate_rejects_swapped_sides():
    rig = bones("unreal_ue4")
    swapped = {}
    for j, b in EXPECTED["unreal_ue4"][1].items():
        other = j.replace("Left", "#").replace("Right", "Left").replace("#", "Right")
        swapped[other] = b
    with pytest.raises(MappingError, match="left and right are swapped"):
        validate_mapping(BoneMapping(swapped), rig)


def test_validate_rejects_a_bone_above_the_other_side():
    rig = []
    for b, p in bones("mixamo_mixamorig"):
        if b in ("mixamorig:LeftUpLeg", "mixamorig:RightUpLeg"):
            p = "mixamorig:LegRoot"
        rig.append((b, p))
        if b == "mixamorig:Hips":
            rig.append(("mixamorig:LegRoot", "mixamorig:Hips"))
    joints = dict(mixamo_expected("mixamorig:"), LeftUpLeg="mixamorig:LegRoot")
    with pytest.raises(MappingError, match="LeftUpLeg bone 'mixamorig:LegRoot' is above RightUpLeg"):
        validate_mapping(BoneMapping(joints), rig)
    assert detect_mapping(rig).joints == mixamo_expected("mixamorig:")  # in-between bones are fine


def test_validate_rejects_unknown_bones_joints_and_duplicates():
    rig = bones("unreal_ue4")
    good = dict(EXPECTED["unreal_ue4"][1])
    with pytest.raises(MappingError, match="'nope', which is not a bone of this rig"):
        validate_mapping(BoneMapping(dict(good, Head="nope")), rig)
    with pytest.raises(MappingError, match="'Tail' is not one of the 22 canonical joints"):
        validate_mapping(BoneMapping(dict(good, Tail="root")), rig)
    with pytest.raises(MappingError, match="'hand_l' is mapped to both"):
        validate_mapping(BoneMapping(dict(good, LeftForeArm="hand_l")), rig)


# --------------------------------------------------------------------------------------------------
# Overrides


def test_override_valid():
    m = detect_mapping(bones("unreal_ue5"), overrides={"Spine1": "spine_02", "Neck": "neck_02"})
    assert m.bone("Spine1") == "spine_02" and m.bone("Neck") == "neck_02"
    assert m.preset == "unreal"
    assert {j: b for j, b in m.joints.items() if j not in ("Spine1", "Neck")} == {
        j: b for j, b in EXPECTED["unreal_ue5"][1].items() if j not in ("Spine1", "Neck")}


def test_override_unknown_bone_or_joint():
    with pytest.raises(MappingError, match="Cannot override LeftHand: 'hand_left' is not a bone of this rig"):
        detect_mapping(bones("unreal_ue4"), overrides={"LeftHand": "hand_left"})
    with pytest.raises(MappingError, match="Cannot override 'LeftPaw'"):
        detect_mapping(bones("unreal_ue4"), overrides={"LeftPaw": "hand_l"})


def test_override_removes_optional_joint():
    m = detect_mapping(bones("unreal_ue4"), overrides={"LeftToeBase": None, "Neck": None})
    assert m.bone("LeftToeBase") is None and m.bone("Neck") is None
    assert m.missing() == ["Neck", "LeftToeBase"]


def test_override_removing_required_joint_fails():
    with pytest.raises(MappingError, match="Cannot map rig: missing LeftHand"):
        detect_mapping(bones("unreal_ue4"), overrides={"LeftHand": None})


def test_override_result_is_validated():
    with pytest.raises(MappingError, match="is not below"):
        detect_mapping(bones("unreal_ue4"), overrides={"LeftHand": "upperarm_l", "LeftArm": "hand_l"})
    with pytest.raises(MappingError, match="mapped to both"):
        detect_mapping(bones("unreal_ue4"), overrides={"LeftForeArm": "hand_l"})


def test_override_completes_a_rig_detection_could_not_map():
    rig = [(b.replace("LeftHand", "LeftPaw"), p and p.replace("LeftHand", "LeftPaw"))
           for b, p in bones("mixamo_mixamorig")]
    with pytest.raises(MappingError, match="missing LeftHand"):
        detect_mapping(rig)
    m = detect_mapping(rig, overrides={"LeftHand": "mixamorig:LeftPaw"})
    assert m.joints == dict(mixamo_expected("mixamorig:"), LeftHand="mixamorig:LeftPaw")


# --------------------------------------------------------------------------------------------------
# BoneMapping: accessors, files


def test_bone_mapping_accessors():
    m = detect_mapping(bones("bandai_namco"))
    assert m.bone("Spine2") == "Chest" and m.bone("Spine1") is None
    assert m.missing() == ["Spine1"]
    with pytest.raises(KeyError):
        m.bone("Chest")


def test_save_load_round_trip(tmp_path):
    m = detect_mapping(bones("vroid_no_upperchest"))
    path = tmp_path / "mapping.json"
    m.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == mapping_module.FORMAT_VERSION and data["preset"] == "vroid"
    assert list(data["joints"]) == [j for j in JOINTS if j in m.joints]  # canonical order
    loaded = BoneMapping.load(path)
    assert loaded == m
    assert BoneMapping.from_dict(m.to_dict()) == m
    generic = detect_mapping(bones("biped_3dsmax"))
    generic.save(path)
    assert BoneMapping.load(path) == generic and BoneMapping.load(path).preset is None


@pytest.mark.parametrize("content, message", [
    ("{not json", "is not valid JSON \\(line 1"),
    ("[1, 2]", "expected a JSON object"),
    ('{"joints": {}}', 'no "format" key'),
    ('{"format": 99, "joints": {}}', "unsupported format version 99"),
    ('{"format": "1", "joints": {}}', '"format" must be an integer'),
    ('{"format": 1, "joints": []}', '"joints" must be an object'),
    ('{"format": 1, "joints": {"Tail": "x"}}', "unknown joint 'Tail'"),
    ('{"format": 1, "joints": {"Hips": 3}}', "bone of Hips must be a non-empty string"),
    ('{"format": 1, "joints": {"Hips": "a", "Spine": "a"}}', "used for both Hips and Spine"),
    ('{"format": 1, "preset": 5, "joints": {}}', '"preset" must be a string or null'),
])
def test_load_rejects_bad_files(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(MappingError, match=message):
        BoneMapping.load(path)


def test_load_missing_or_binary_file(tmp_path):
    with pytest.raises(MappingError, match="Cannot read bone mapping file"):
        BoneMapping.load(tmp_path / "absent.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(MappingError, match="not UTF-8"):
        BoneMapping.load(tmp_path / "bin.json")


# --------------------------------------------------------------------------------------------------
# Names and extra bones


def test_normalize_name():
    assert normalize_name("mixamorig:LeftHandIndex1") == "lefthandindex1"
    assert normalize_name("mixamorig1:Hips") == "hips"
    assert normalize_name("Armature|mixamorig:Hips") == "hips"
    assert normalize_name("Armature|DEF-spine.001") == "def-spine.001"
    assert normalize_name("  Bip01 L Hand ") == "bip01 l hand"


def test_match_extra_bones_between_mixamo_prefixes():
    src, tgt = bones("mixamo_mixamorig"), bones("mixamo_mixamorig1")
    pairs = match_extra_bones(src, detect_mapping(src), tgt, detect_mapping(tgt))
    mapped = set(mixamo_expected("mixamorig1:").values())
    assert ("mixamorig:LeftHandIndex1", "mixamorig1:LeftHandIndex1") in pairs
    assert ("mixamorig:HeadTop_End", "mixamorig1:HeadTop_End") in pairs
    assert ("mixamorig:RightToe_End", "mixamorig1:RightToe_End") in pairs
    assert all(normalize_name(s) == normalize_name(t) for s, t in pairs)
    assert not {t for _, t in pairs} & mapped
    # every unmapped source bone except the eyes (only the target has them) is matched
    assert len(pairs) == len(src) - 22
    assert not any("Eye" in t for _, t in pairs)
    # target hierarchy order: parents first
    order = [b for b, _ in tgt]
    assert [order.index(t) for _, t in pairs] == sorted(order.index(t) for _, t in pairs)


def test_match_extra_bones_requires_the_same_owner_joint():
    src = bones("mixamo_noprefix")
    tgt = [(b, "RightHand" if b == "LeftHandIndex1" else p) for b, p in src]  # finger moved to the other hand
    pairs = match_extra_bones(src, detect_mapping(src), tgt, detect_mapping(tgt))
    assert ("LeftHandMiddle1", "LeftHandMiddle1") in pairs
    assert not any(t.startswith("LeftHandIndex") for _, t in pairs)


def test_match_extra_bones_across_conventions():
    ue4, ue5 = bones("unreal_ue4"), bones("unreal_ue5")
    pairs = match_extra_bones(ue4, detect_mapping(ue4), ue5, detect_mapping(ue5))
    assert ("index_01_l", "index_01_l") in pairs and ("root", "root") in pairs
    assert ("spine_02", "spine_02") not in pairs  # unmapped in UE5 but mapped (Spine1) in UE4
    mix, cc = bones("mixamo_mixamorig"), bones("reallusion_cc")
    assert match_extra_bones(mix, detect_mapping(mix), cc, detect_mapping(cc)) == []


# --------------------------------------------------------------------------------------------------
# Properties


@settings(max_examples=20, deadline=None)
@given(st.sampled_from(sorted(EXPECTED)), st.randoms(use_true_random=False))
def test_bone_order_does_not_matter(name, rnd):
    rig = bones(name)
    rnd.shuffle(rig)
    m = detect_mapping(rig)
    assert (m.preset, m.joints) == EXPECTED[name]
