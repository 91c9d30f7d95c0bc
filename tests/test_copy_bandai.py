"""Copy of real Bandai Namco motion capture onto test characters of other conventions
reproduces the source's world bone directions (issue: median ≤ 2°, p95 ≤ 5° per segment)."""
from __future__ import annotations

import numpy as np
import pytest

import rigs
from r2et_blender.core import skeleton as S

CLIPS = ["dataset-1_bye_feminine_001.bvh", "dataset-1_walk_chimpira_002.bvh"]
TARGETS = [
    dict(convention="mixamo", rest="T", prefix="mixamorig:"),
    dict(convention="ue", rest="A", height=1.9, arm_scale=1.1, units="cm"),
    dict(convention="rigify", rest="A", height=1.55, leg_scale=0.9, y_up=True),
]
SEGMENTS = {**S.LIMB_SEGMENTS, **S.SPINE_SEGMENTS}


def _segment_directions(arm, frames):
    import bpy

    from r2et_blender.blender import scene_reader
    from r2et_blender.core.mapping import detect_mapping

    joints = detect_mapping(scene_reader.bone_list(arm)).joints
    names = [joints.get(j) for j in S.JOINTS]
    out = np.zeros((len(frames), len(SEGMENTS), 3))
    for k, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        mw = np.array(arm.matrix_world)
        pos = {}
        for j, n in enumerate(names):
            if n is not None:
                h = mw @ np.r_[np.array(arm.pose.bones[n].head), 1.0]
                pos[j] = h[:3]
        for s, (a, b) in enumerate(SEGMENTS.values()):
            v = pos[b] - pos[a]
            out[k, s] = v / np.linalg.norm(v)
    return out


@pytest.mark.parametrize("clip", CLIPS)
@pytest.mark.parametrize("target", TARGETS, ids=lambda t: f"{t['convention']}-{t['rest']}")
def test_copy_reproduces_world_bone_directions(empty_scene, bandai_clip, clip, target):
    from r2et_blender.blender import file_io, pipeline

    src_objs = file_io.import_file(bandai_clip(clip))
    source = file_io.pick_armature(src_objs, role="source")
    tgt, _mesh = rigs.build_character(location=(1.5, 0.0, 0.0), **target)
    src_action = source.animation_data.action
    src_keys = _action_signature(src_action)

    report = pipeline.retarget_objects(source, tgt, method="copy")
    assert report.frames > 100

    frames = np.arange(1, report.frames + 1, 3)
    a = _segment_directions(source, frames)
    b = _segment_directions(tgt, frames)
    err = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
    for s, name in enumerate(SEGMENTS):
        med, p95 = np.median(err[:, s]), np.percentile(err[:, s], 95)
        assert med <= 2.0 and p95 <= 5.0, f"{name}: median {med:.2f}°, p95 {p95:.2f}°"
    # The source action is untouched.
    assert _action_signature(src_action) == src_keys


def _action_signature(action):
    from bpy_extras import anim_utils

    slot = action.slots[0]
    bag = anim_utils.action_get_channelbag_for_slot(action, slot)
    sig = []
    for fc in bag.fcurves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        sig.append((fc.data_path, fc.array_index, co.tobytes()))
    return sig
