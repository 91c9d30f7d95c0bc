"""Rigs that must work (issue #17): a one-bone spine (Hips → Chest → Neck → Head), a Rigify-style
``DEF-spine`` chain whose last bone is the head, and BVH files as targets.

The rigs are the test characters of ``tests/rigs.py`` edited in edit mode; the runs use Copy
(``pipeline.retarget_objects``, the path of the operator and the command line).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import rigs


def _edit(arm, fn) -> None:
    import bpy

    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        fn(arm.data.edit_bones)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")


def one_bone_spine(name: str, **kw):
    """A Mixamo character whose Spine, Spine1 and Spine2 are one bone 'Chest' (hips to neck)."""
    arm, mesh = rigs.build_character("mixamo", "T", name=name, **kw)

    def edit(eb):
        chest, top = eb["Spine"], eb["Spine2"]
        chest.tail = top.tail.copy()
        for child in list(top.children):
            child.use_connect = False
            child.parent = chest
        eb.remove(eb["Spine1"])
        eb.remove(eb["Spine2"])
        chest.name = "Chest"

    _edit(arm, edit)
    if mesh is not None:  # the three spine groups become the chest's (renaming the bone renamed its group)
        for g in ("Spine1", "Spine2"):
            mesh.vertex_groups.remove(mesh.vertex_groups[g])
        chest = mesh.vertex_groups["Chest"]
        for v in mesh.data.vertices:
            if not v.groups:
                chest.add([v.index], 1.0, "REPLACE")
    return arm, mesh


def _animate(arm, bone: str, angle: float = 0.5, frames=(1, 11)):
    import bpy

    pb = arm.pose.bones[bone]
    pb.rotation_mode = "QUATERNION"
    for i, f in enumerate(frames):
        a = angle * i
        pb.rotation_quaternion = (np.cos(a / 2), np.sin(a / 2), 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    bpy.context.view_layer.update()


def test_one_bone_spine_maps_and_carries_the_spine(empty_scene):
    from r2et_blender.blender import pipeline, scene_reader
    from r2et_blender.core import quaternion as Q
    from r2et_blender.core import skeleton as S

    src, _ = one_bone_spine("Physics", with_mesh=False, location=(-1.5, 0, 0))
    _animate(src, "Chest")
    rig = scene_reader.read_rig(src, role="source")
    assert rig.mapping["Spine"] == "Chest" and "Spine1" not in rig.mapping and "Spine2" not in rig.mapping
    motion, _ = scene_reader.read_motion(src)
    ident = Q.identity((motion.num_frames,))
    for j in ("Spine1", "Spine2"):  # the rest of the spine: identity
        assert np.allclose(np.abs((motion.rotations[:, S.JOINT_INDEX[j]] * ident).sum(-1)), 1.0, atol=1e-6)
    bend = motion.rotations[-1, S.JOINT_INDEX["Spine"]]
    assert abs(bend[0]) < np.cos(0.2)  # the one spine bone carries the whole bend (0.5 rad)

    tgt, _ = rigs.build_character("mixamo", "T", name="Tgt", resolution=0.5)
    report = pipeline.retarget_objects(src, tgt, method="copy")
    assert report.frames == motion.num_frames
    # and the other way round: the one-bone spine as the target of a normal rig
    src2, _ = rigs.build_character("mixamo", "T", name="Normal", with_mesh=False, location=(3, 0, 0))
    _animate(src2, "Spine1")
    tgt2, _ = one_bone_spine("PhysicsTarget", resolution=0.5, location=(-3, 0, 0))
    report = pipeline.retarget_objects(src2, tgt2, method="copy")
    assert report.keys > 0 and tgt2.animation_data.action is not None


def test_rigify_chain_whose_last_bone_is_the_head(empty_scene):
    from r2et_blender.blender import pipeline, scene_reader

    tgt, mesh = rigs.build_character("rigify", "T", name="Rigify5", resolution=0.5)

    def edit(eb):  # DEF-spine.005 (mid neck) removed; the head becomes DEF-spine.005
        head = eb["DEF-spine.006"]
        head.use_connect = False
        head.parent = eb["DEF-spine.004"]
        eb.remove(eb["DEF-spine.005"])
        head.name = "DEF-spine.005"

    _edit(tgt, edit)
    mesh.vertex_groups.remove(mesh.vertex_groups["DEF-spine.005"])
    mesh.vertex_groups["DEF-spine.006"].name = "DEF-spine.005"
    rig = scene_reader.read_rig(tgt, role="target")
    assert rig.mapping["Head"] == "DEF-spine.005" and rig.mapping["Neck"] == "DEF-spine.004"
    src, _ = rigs.build_character("mixamo", "T", name="Src", with_mesh=False, location=(-2, 0, 0))
    _animate(src, "Head")
    report = pipeline.retarget_objects(src, tgt, method="copy")
    assert report.keys > 0


def _single_frames(clip: Path, count: int, folder: Path) -> list[Path]:
    """``count`` one-frame BVH files cut evenly from ``clip``."""
    head, motion = clip.read_text().split("MOTION", 1)
    lines = [ln for ln in motion.strip().splitlines() if ln.strip()]
    frames = lines[2:]
    out = []
    for k in np.linspace(0, len(frames) - 1, count).round().astype(int):
        p = folder / f"walk_frame_{k:03d}.bvh"
        p.write_text(head + f"MOTION\nFrames: 1\n{lines[1]}\n{frames[k]}\n")
        out.append(p)
    return out


def test_single_walk_frames_find_their_t_pose(empty_scene, bandai_clip, tmp_path):
    """The Bandai rest is a straight line: each single frame of a walk is its own reference, also
    mid-stride with the knee bent (the issue: 12 of 23 were refused)."""
    import bpy

    from r2et_blender.blender import file_io, scene_reader

    for path in _single_frames(bandai_clip("dataset-1_walk_normal_001.bvh"), 23, tmp_path):
        bpy.ops.wm.read_homefile(use_empty=True)
        arm = file_io.pick_armature(file_io.import_file(path), role="source")
        motion, rig = scene_reader.read_motion(arm)
        assert motion.num_frames == 1 and rig.reference == "frame 1", (path.name, rig.reference)


def test_not_standing_says_what_is_needed():
    """A reference that is no standing humanoid: the message names the worst joint and its angle."""
    from r2et_blender.core import skeleton as S
    from r2et_blender.core import tpose

    p = np.zeros((S.NUM_JOINTS, 3))
    p[S.JOINT_INDEX["Hips"]] = (0, 1, 0)
    for name, xyz in {"Spine": (0, 1.1, 0), "Spine2": (0, 1.3, 0), "Head": (0, 1.6, 0),
                      "LeftUpLeg": (0.1, 1, 0), "LeftLeg": (0.1, 0.55, 0), "LeftFoot": (0.1, 0.55, -0.45),
                      "RightUpLeg": (-0.1, 1, 0), "RightLeg": (-0.1, 0.55, 0), "RightFoot": (-0.1, 0.1, 0),
                      "LeftArm": (0.2, 1.3, 0), "LeftForeArm": (0.5, 1.3, 0), "LeftHand": (0.7, 1.3, 0),
                      "RightArm": (-0.2, 1.3, 0), "RightForeArm": (-0.5, 1.3, 0), "RightHand": (-0.7, 1.3, 0)}.items():
        p[S.JOINT_INDEX[name]] = xyz
    present = np.array([j not in ("Spine1", "Neck", "LeftShoulder", "RightShoulder", "LeftToeBase",
                                  "RightToeBase") for j in S.JOINTS])
    bent = tpose.align_to_tpose(p, present)  # the left knee bent 90°: a walk, still standing
    assert bent.is_standing_reference() and bent.standing_problem() == ""
    p[S.JOINT_INDEX["LeftFoot"]] = (0.1, 0.9, -0.2)  # bent far back: a kneel
    kneel = tpose.align_to_tpose(p, present)
    assert not kneel.is_standing_reference()
    assert kneel.standing_problem().startswith("LeftLeg bent 1") and "(at most 120°)" in kneel.standing_problem()


def test_bvh_as_target_whose_first_frame_lies(bandai_clip, tmp_path, capsys):
    """A BVH target (straight-line rest) whose first frame lies on its back: its T-pose comes from
    the frame of its own action that stands; the result is written."""
    from test_file_formats import run_cli, stderr_lines

    text = bandai_clip("dataset-1_walk_normal_001.bvh").read_text()
    head, motion = text.split("MOTION", 1)
    lines = [ln for ln in motion.strip().splitlines() if ln.strip()]
    first = lines[2].split()
    first[4] = str(float(first[4]) + 90.0)  # the root's X rotation: lying
    target = tmp_path / "lying_first.bvh"
    target.write_text(head + "MOTION\n" + f"Frames: {len(lines) - 1}\n{lines[1]}\n" + " ".join(first) + "\n"
                      + "\n".join(lines[2:]) + "\n")
    source = bandai_clip("dataset-1_bye_feminine_001.bvh")
    out = tmp_path / "bye_on_bvh.bvh"
    code = run_cli("retarget", "-s", source, "-t", target, "-o", out, "-m", "copy", "--fps", "10")
    lines = stderr_lines(capsys.readouterr().err)
    assert code == 0, lines
    assert out.is_file() and out.read_text().startswith("HIERARCHY")
