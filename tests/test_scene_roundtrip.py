"""A pose written through the key writer and read back through the scene reader matches
(rotations and positions to 1e-4), on rigs with different conventions, units, axes, rest poses
and rotation modes; plus extra-bone copying and object transforms of the source."""
from __future__ import annotations

import numpy as np
import pytest

import rigs
from r2et_blender.core import kinematics, quaternion as Q, skeleton as S
from r2et_blender.core.types import RetargetResult


@pytest.fixture
def scene30(empty_scene):
    """An empty scene at 30 fps, the rate of the synthetic results."""
    empty_scene.render.fps = 30
    return empty_scene


def _random_result(rig, frames=40, fps=30.0, seed=0):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(S.NUM_JOINTS, 3))
    phase = rng.uniform(0, 2 * np.pi, size=S.NUM_JOINTS)
    t = np.arange(frames)[:, None]
    angle = 0.6 * np.sin(0.15 * t + phase)  # smooth, up to ~35°
    rot = Q.from_axis_angle(np.broadcast_to(axis, (frames, S.NUM_JOINTS, 3)), angle)
    rot[:, ~rig.present] = Q.identity()  # joints without a bone cannot carry a rotation
    root = rig.tpose_offsets[0] + np.c_[0.02 * t, 0.05 * np.sin(0.2 * t), 0.03 * t]
    return RetargetResult("test", rot, root, fps=fps)


def _compare(motion, result, rig):
    err = np.degrees(Q.angle_between(motion.rotations[:, rig.present], result.rotations[:, rig.present]))
    assert err.max() < np.degrees(1e-4), f"rotation error {err.max():.2e}°"
    expected = kinematics.forward_kinematics(result.rotations, rig.tpose_offsets, root_position=result.root_positions)[1]
    got = motion.positions()
    assert np.abs(got - expected).max() < 1e-4
    assert np.abs(motion.root_positions - result.root_positions).max() < 1e-4


CASES = [
    dict(convention="mixamo", rest="T"),
    dict(convention="ue", rest="A", units="cm"),
    dict(convention="rigify", rest="A", y_up=True, yaw=0.7, location=(2.0, -1.0, 0.5)),
    dict(convention="mixamo", rest="A", units="cm", y_up=True, prefix="mixamorig:"),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(str(v) for v in c.values()))
def test_write_then_read_matches(scene30, case):
    from r2et_blender.blender import key_writer, scene_reader

    arm, _ = rigs.build_character(**case)
    rig = scene_reader.read_rig(arm)
    result = _random_result(rig)
    key_writer.write_result(arm, rig, result, action_name="roundtrip", frame_start=1)
    motion, _ = scene_reader.read_motion(arm, rig=rig, fps=30.0, extras=False)
    assert motion.num_frames == result.num_frames
    _compare(motion, result, rig)


def test_blender_pose_matches_solved_pose(scene30):
    """The pose Blender evaluates equals the pose the core solved (all bones, world frame)."""
    import bpy

    from r2et_blender.blender import key_writer, scene_reader
    from r2et_blender.core import rig as rig_mod

    arm, _ = rigs.build_character("ue", "A", units="cm")
    rig = scene_reader.read_rig(arm)
    result = _random_result(rig, frames=5)
    key_writer.write_result(arm, rig, result, action_name="solve", frame_start=1)
    _, _, pose, _ = rig_mod.pose_from_result(rig, result.rotations, result.root_positions)
    order = scene_reader._pose_index(arm, [arm.data.bones[n] for n in rig.bone_names])
    for k in range(5):
        bpy.context.scene.frame_set(1 + k)
        got, _ = rig_mod.world_pose(scene_reader.world_from_armature(arm), scene_reader._pose_matrices(arm, order))
        assert np.degrees(Q.angle_between(got, pose[k])).max() < 1e-3


def test_fractional_frames_by_time(empty_scene):
    """A 30 fps result in a 24 fps scene lands on fractional frames and reads back by time."""
    import bpy

    from r2et_blender.blender import key_writer, scene_reader

    bpy.context.scene.render.fps = 24
    arm, _ = rigs.build_character("mixamo", "T")
    rig = scene_reader.read_rig(arm)
    result = _random_result(rig, frames=31, fps=30.0)
    key_writer.write_result(arm, rig, result, action_name="fps", frame_start=1)
    start, end = scene_reader.action_range(arm)
    assert end == pytest.approx(1 + 30 * 24 / 30)
    motion, _ = scene_reader.read_motion(arm, rig=rig, fps=30.0, extras=False)
    assert motion.num_frames == 31 and motion.fps == 30.0
    _compare(motion, result, rig)


def test_euler_bvh_target_with_missing_joint(empty_scene, bandai_clip):
    """A BVH-imported armature (Euler ZXY bones, straight-line rest, no Spine1) as a target."""
    from r2et_blender.blender import file_io, key_writer, scene_reader

    arm = file_io.pick_armature(file_io.import_file(bandai_clip("dataset-1_bye_feminine_001.bvh")), role="source")
    assert arm.pose.bones["Hips"].rotation_mode == "ZXY"
    rig = scene_reader.read_rig(arm)  # straight-line rest: its current (standing) pose is the reference
    assert rig.reference != "rest" and not rig.present[S.JOINT_INDEX["Spine1"]]
    result = _random_result(rig)
    key_writer.write_result(arm, rig, result, action_name="euler", frame_start=1)
    motion, _ = scene_reader.read_motion(arm, rig=rig, fps=30.0, extras=False)
    _compare(motion, result, rig)


def test_extra_bones_copied_by_name(scene30):
    """Fingers both rigs have (different prefixes, proportions) follow the source."""
    from r2et_blender.blender import key_writer, pipeline, scene_reader

    src, _ = rigs.build_character("mixamo", "T", prefix="mixamorig:", with_mesh=False)
    src_rig = scene_reader.read_rig(src)
    result = _random_result(src_rig)
    rng = np.random.default_rng(3)
    finger = "lefthandindex1"
    result.extra_rotations = {finger: Q.from_axis_angle(rng.normal(size=3), np.linspace(0, 1.2, result.num_frames))}
    key_writer.write_result(src, src_rig, result, action_name="fingers", frame_start=1)

    tgt, _ = rigs.build_character("mixamo", "A", height=1.5, arm_scale=1.1, location=(2, 0, 0))
    pipeline.retarget_objects(src, tgt, method="copy")
    a, _ = scene_reader.read_motion(src, rig=src_rig, fps=30.0)
    b, _ = scene_reader.read_motion(tgt, fps=30.0)
    assert np.degrees(Q.angle_between(a.extra_rotations[finger], b.extra_rotations[finger])).max() < 1e-3
    assert np.degrees(Q.angle(b.extra_rotations[finger][-1])) > 30  # it really moved

    pipeline.retarget_objects(src, tgt, method="copy", copy_extras=False)
    c, _ = scene_reader.read_motion(tgt, fps=30.0)
    assert np.degrees(Q.angle(c.extra_rotations[finger])).max() < 1e-3  # left at rest


def test_source_object_transform_is_applied(scene30):
    """The same motion on a source in centimetres, Y-up, rotated and moved gives the same
    canonical motion (object transforms are read, never applied to the objects)."""
    from r2et_blender.blender import key_writer, scene_reader

    plain, _ = rigs.build_character("mixamo", "T", with_mesh=False)
    fancy, _ = rigs.build_character("mixamo", "T", units="cm", y_up=True, with_mesh=False)
    rig_plain = scene_reader.read_rig(plain)
    rig_fancy = scene_reader.read_rig(fancy)
    result = _random_result(rig_plain)
    key_writer.write_result(plain, rig_plain, result, action_name="a", frame_start=1)
    key_writer.write_result(fancy, rig_fancy, result, action_name="b", frame_start=1)
    scale_before = tuple(fancy.scale)
    a, _ = scene_reader.read_motion(plain, fps=30.0)
    b, _ = scene_reader.read_motion(fancy, fps=30.0)
    assert tuple(fancy.scale) == scale_before
    assert np.degrees(Q.angle_between(a.rotations, b.rotations)).max() < 1e-3
    assert np.abs(a.root_positions - b.root_positions).max() < 1e-4
    assert np.abs(a.offsets - b.offsets).max() < 1e-4


def test_previous_action_kept_and_source_untouched(empty_scene):
    import bpy

    from r2et_blender.blender import key_writer, pipeline, scene_reader

    src, _ = rigs.build_character("ue", "A", with_mesh=False)
    rig = scene_reader.read_rig(src)
    key_writer.write_result(src, rig, _random_result(rig), action_name="src_motion", frame_start=1)
    tgt, _ = rigs.build_character("mixamo", "T", location=(2, 0, 0))
    old = bpy.data.actions.new("old_target_action")
    tgt.animation_data_create().action = old
    n_actions = len(bpy.data.actions)
    report = pipeline.retarget_objects(src, tgt)
    assert report.previous_action == "old_target_action"
    assert old.use_fake_user and old.name in bpy.data.actions
    assert tgt.animation_data.action.name == report.action != "old_target_action"
    assert src.animation_data.action.name == "src_motion"
    assert len(bpy.data.actions) == n_actions + 1


def test_connected_hips_gets_root_motion_on_its_parent(scene30):
    """A hips bone connected to its parent cannot translate: the root motion goes to the parent."""
    import bpy

    from r2et_blender.blender import key_writer, scene_reader

    arm, _ = rigs.build_character("ue", "A")
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    eb = arm.data.edit_bones
    eb["root"].tail = eb["pelvis"].head
    eb["pelvis"].use_connect = True
    bpy.ops.object.mode_set(mode="OBJECT")
    rig = scene_reader.read_rig(arm)
    assert rig.connected[rig.bone_index("pelvis")]
    result = _random_result(rig)
    key_writer.write_result(arm, rig, result, action_name="connected", frame_start=1)
    motion, _ = scene_reader.read_motion(arm, rig=rig, fps=30.0, extras=False)
    _compare(motion, result, rig)


def test_copy_reads_no_target_body(empty_scene, monkeypatch):
    """Copy copies rotations onto the skeleton: without the readout it never reads the target's
    mesh (its skin weights are most of the reading time), so a mesh the target deforms but
    whose vertex groups were lost does not stop it; R²ET reads the body and names the mesh."""
    import bpy

    from r2et_blender.blender import key_writer, pipeline, scene_reader
    from r2et_blender.core.errors import R2ETError

    src, _ = rigs.build_character("ue", "A", with_mesh=False)
    rig = scene_reader.read_rig(src)
    key_writer.write_result(src, rig, _random_result(rig, frames=12), action_name="src_motion", frame_start=1)
    tgt, mesh = rigs.build_character("mixamo", "T", location=(2, 0, 0), resolution=0.5)
    reads = []
    real = scene_reader._mesh_arrays
    monkeypatch.setattr(scene_reader, "_mesh_arrays", lambda ob, r: reads.append(ob.name) or real(ob, r))
    keyed = pipeline.retarget_objects(src, tgt, method="copy")
    assert reads == [] and keyed.frames > 0
    pipeline.retarget_objects(src, tgt, method="copy", readout=True)   # the readout needs the body
    assert reads == [mesh.name]
    mesh.vertex_groups.clear()
    again = pipeline.retarget_objects(src, tgt, method="copy")
    assert again.frames == keyed.frames
    from bpy_extras import anim_utils

    def keys(name):
        action = bpy.data.actions[name]
        bag = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
        return [(fc.data_path, fc.array_index, tuple(k.co)) for fc in bag.fcurves for k in fc.keyframe_points]

    assert keys(keyed.action) == keys(again.action) != []
    with pytest.raises(R2ETError, match="no skin weights"):
        pipeline.retarget_objects(src, tgt, method="r2et_wo_gw")
