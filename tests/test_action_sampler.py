"""The scene reader's bulk sampling of an action (blender/action_sampler.py with core/fcurve_eval.py
and core/bone_pose.py) gives the pose frame_set gives, on real clips and test rigs, and leaves
every rig it cannot reproduce to frame_set."""
from __future__ import annotations

import math

import numpy as np
import pytest

import rigs

pytest.importorskip("bpy")


def _frame_set(arm, frames):
    from r2et_blender.blender import scene_reader

    steps = scene_reader.frame_set_poses(arm, scene_reader.ordered_bones(arm), frames)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _assert_same_as_frame_set(arm, frames):
    """Bulk sampling matches frame_set to float32 rounding (relative to the rig's size)."""
    from r2et_blender.blender import action_sampler, scene_reader

    import bpy

    assert action_sampler.problem(arm) is None
    bpy.context.view_layer.update()
    before = (bpy.context.scene.frame_current, list(np.array(arm.matrix_world).ravel()))
    fast = action_sampler.sample(arm, scene_reader.ordered_bones(arm), frames)
    assert (bpy.context.scene.frame_current, list(np.array(arm.matrix_world).ravel())) == before
    slow_mats, slow_worlds = _frame_set(arm, frames)
    size = max(1.0, np.abs(slow_mats[..., :3, 3]).max())
    np.testing.assert_allclose(fast[0][..., :3, :3], slow_mats[..., :3, :3], atol=5e-5)  # float32 chains
    np.testing.assert_allclose(fast[0][..., :3, 3], slow_mats[..., :3, 3], atol=5e-6 * size)
    np.testing.assert_allclose(fast[1], slow_worlds, atol=2e-5 * max(1.0, np.abs(slow_worlds).max()))


def test_bandai_clip_matches_frame_set(empty_scene, bandai_clip):
    """A BVH import (ZXY Euler bones, root location, object scale 0.01), at the scene's rate and
    resampled at 24 fps (fractional frames between the keys)."""
    from r2et_blender.blender import file_io, scene_reader

    arm = file_io.pick_armature(file_io.import_file(bandai_clip("dataset-1_bye_feminine_001.bvh")), role="source")
    start, end = scene_reader.action_range(arm)
    scene_fps = empty_scene.render.fps / empty_scene.render.fps_base
    _assert_same_as_frame_set(arm, scene_reader.sample_frames(start, end, scene_fps, None))
    _assert_same_as_frame_set(arm, scene_reader.sample_frames(start, end, scene_fps, 24.0))


def _animate(arm, rng, object_motion: bool = True):
    """Bezier keys (Blender's default, auto-clamped handles) at fractional frames on the hips'
    location, a quaternion, an XYZ and a ZXY Euler bone, an axis-angle bone, one scaled bone
    and one constant-interpolation curve; optionally the object's own location and rotation."""
    pbs = arm.pose.bones
    names = [pb.name for pb in pbs]
    hips = pbs[names[0]]
    picks = [pbs[n] for n in names[1:len(names):max(1, len(names) // 6)]][:5]
    modes = ["QUATERNION", "XYZ", "ZXY", "AXIS_ANGLE", "QUATERNION"]
    keys = [1.0, 4.5, 9.25, 13.0, 20.0]
    for pb, mode in zip(picks, modes):
        pb.rotation_mode = mode
    for f in keys:
        hips.location = rng.normal(0, 0.1, 3)
        hips.keyframe_insert("location", frame=f)
        for pb in picks:
            if pb.rotation_mode == "QUATERNION":
                q = rng.normal(0, 1, 4)
                pb.rotation_quaternion = q / np.linalg.norm(q) * rng.uniform(0.8, 1.2)  # Blender normalises
                pb.keyframe_insert("rotation_quaternion", frame=f)
            elif pb.rotation_mode == "AXIS_ANGLE":
                pb.rotation_axis_angle = [rng.uniform(-2, 2), *rng.normal(0, 1, 3)]
                pb.keyframe_insert("rotation_axis_angle", frame=f)
            else:
                pb.rotation_euler = rng.uniform(-1.5, 1.5, 3)
                pb.keyframe_insert("rotation_euler", frame=f)
        picks[-1].scale = rng.uniform(0.7, 1.3, 3)
        picks[-1].keyframe_insert("scale", frame=f)
        if object_motion:
            arm.location = rng.normal(0, 0.5, 3)
            arm.rotation_euler = rng.uniform(-0.5, 0.5, 3)
            arm.keyframe_insert("location", frame=f)
            arm.keyframe_insert("rotation_euler", frame=f)
    from bpy_extras import anim_utils

    ad = arm.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    fc = next(c for c in bag.fcurves if c.data_path.endswith(".scale"))
    for k in fc.keyframe_points:
        k.interpolation = "CONSTANT"
    # Free handles longer than their segments (Blender shortens them so the curve cannot loop).
    fc = next(c for c in bag.fcurves if c.data_path.endswith(".location"))
    k = fc.keyframe_points[1]
    k.handle_left_type = k.handle_right_type = "FREE"
    k.handle_left = (k.co.x - 6.0, k.co.y - 0.2)
    k.handle_right = (k.co.x + 8.0, k.co.y + 0.3)
    return ad.action


@pytest.mark.parametrize("kind", [
    dict(convention="mixamo", rest="T", prefix="mixamorig:"),
    dict(convention="ue", rest="A", units="cm"),
    dict(convention="rigify", rest="A", y_up=True),
])
def test_test_rigs_match_frame_set(empty_scene, kind):
    arm, _ = rigs.build_character(with_mesh=False, fingers=False, **kind)
    _animate(arm, np.random.default_rng(len(kind["convention"])))
    # Between keys, on keys, near a key (within 1e-4 frame: the key's value), before and after them.
    frames = np.r_[np.linspace(-2.0, 23.0, 151), 4.495, 9.258, 13.004, 4.50004, 12.99996]
    _assert_same_as_frame_set(arm, frames)


def _animated_rig(rng):
    arm, _ = rigs.build_character(convention="mixamo", with_mesh=False, fingers=False)
    _animate(arm, rng, object_motion=False)
    return arm


def _fcurve(arm, suffix: str):
    from bpy_extras import anim_utils

    ad = arm.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return next(c for c in bag.fcurves if c.data_path.endswith(suffix))


def _constraint(arm):
    c = arm.pose.bones["Spine"].constraints.new("LIMIT_ROTATION")
    c.use_limit_x = c.use_limit_y = c.use_limit_z = True  # changes the pose: frame_set must be used


def _driver(arm):
    arm.pose.bones["Spine"].driver_add("location", 0).driver.expression = "0.3"


def _nla(arm):
    import bpy

    other = bpy.data.actions.new("other")
    arm.animation_data.nla_tracks.new().strips.new("other", 1, other)


def _parent(arm):
    import bpy

    empty = bpy.data.objects.new("mover", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.keyframe_insert("location", frame=1)
    empty.location.x = 2.0
    empty.keyframe_insert("location", frame=20)
    arm.parent = empty


def _object_deltas(arm):
    arm.delta_location = (0.0, 1.0, 0.0)
    arm.keyframe_insert("location", frame=1)


def _cyclic(arm):
    arm.animation_data.action.use_frame_range = True
    arm.animation_data.action.use_cyclic = True


TRIGGERS = {
    "constraint": _constraint,
    "driver": _driver,
    "nla": _nla,
    "modifier": lambda arm: _fcurve(arm, ".location").modifiers.new("NOISE"),
    "interpolation": lambda arm: setattr(_fcurve(arm, ".location").keyframe_points[1], "interpolation", "ELASTIC"),
    "extrapolation": lambda arm: setattr(_fcurve(arm, ".location"), "extrapolation", "LINEAR"),
    "muted curve": lambda arm: setattr(_fcurve(arm, ".location"), "mute", True),
    "influence": lambda arm: setattr(arm.animation_data, "action_influence", 0.5),
    "cyclic": _cyclic,
    "animated parent": _parent,
    "object deltas": _object_deltas,
    "inheritance": lambda arm: setattr(arm.data.bones["Spine"], "use_inherit_rotation", False),
    "rest position": lambda arm: setattr(arm.data, "pose_position", "REST"),
    "other channel": lambda arm: arm.keyframe_insert("hide_viewport", frame=1),
}


@pytest.mark.parametrize("trigger", list(TRIGGERS))
def test_each_unmodelled_feature_falls_back_to_frame_set(empty_scene, trigger):
    from r2et_blender.blender import action_sampler, scene_reader

    arm = _animated_rig(np.random.default_rng(3))
    assert action_sampler.problem(arm) is None
    TRIGGERS[trigger](arm)
    reason = action_sampler.problem(arm)
    assert reason, trigger
    assert action_sampler.sample(arm, scene_reader.ordered_bones(arm), np.arange(1.0, 5.0)) is None
    if trigger in ("constraint", "driver", "extrapolation"):  # the read follows Blender's evaluation
        bulk, rig = scene_reader.read_motion(arm)
        frame_set, _ = scene_reader.read_motion(arm, rig, bulk=False)
        np.testing.assert_allclose(bulk.rotations, frame_set.rotations, atol=1e-6)
        np.testing.assert_allclose(bulk.root_positions, frame_set.root_positions, atol=1e-6)


def test_read_motion_bulk_equals_frame_set(empty_scene):
    """The whole read (rig, canonical rotations, root path) is the same either way."""
    from r2et_blender.blender import scene_reader

    arm, _ = rigs.build_character(convention="ue", rest="A", units="cm", with_mesh=False)
    _animate(arm, np.random.default_rng(7))
    bulk, rig = scene_reader.read_motion(arm, fps=24.0)
    slow, rig_slow = scene_reader.read_motion(arm, fps=24.0, bulk=False)
    assert rig.reference == rig_slow.reference and bulk.num_frames == slow.num_frames
    angle = np.degrees(2 * np.arccos(np.clip(np.abs((bulk.rotations * slow.rotations).sum(-1)), 0, 1)))
    assert angle.max() < 0.01
    np.testing.assert_allclose(bulk.root_positions, slow.root_positions, atol=1e-5)
    assert math.isclose(bulk.frame_start, slow.frame_start)
