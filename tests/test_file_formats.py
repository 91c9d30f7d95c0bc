"""File formats through the command line: inputs .bvh/.fbx/.glb/.blend, outputs .blend/.fbx/.glb/.bvh.

Every file is made in temporary folders: target characters exported from ``rigs.build_character``
through Blender's own exporters, source motion from a real Bandai Namco clip (``bandai_clip``) or
from the command line's own outputs. Results are re-imported with the project's importer and
compared, by time, with the source clip: world bone directions, root translation, duration. The
runs use Copy (``-m copy``), whose bone directions equal the source's, so any difference is the
file path's.

The command line runs in-process (``r2et_blender.cli.main``) with ``--fps 10`` (a sample every
0.1 s) to stay fast; ``test_cli.py`` runs it once as a real subprocess.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import rigs
from r2et_blender.core import skeleton as S

CLIP = "dataset-1_bye_feminine_001.bvh"
CLIP_FRAMES = 328  # at 30 fps: 10.9 s
FPS = 10  # --fps: one sample every 0.1 s
TIMES = np.array([0.5, 1.7, 3.0, 4.2, 5.5, 6.8, 8.0, 9.3, 10.8])
"""Seconds from the start of the motion; multiples of 0.1 s, so keys of every stage fall on them."""
SEGMENTS = dict(S.LIMB_SEGMENTS)
ARM_SEGMENTS = ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm")


# ----------------------------------------------------------------------------------------------
# helpers (also used by test_cli.py)


def run_cli(*args) -> int:
    from r2et_blender import cli

    return cli.main([str(a) for a in args])


def stderr_lines(text: str) -> list[str]:
    """Lines as a terminal shows them: a progress bar redraws with '\\r', keep what is last."""
    out = []
    for line in text.splitlines():
        line = line.rsplit("\r", 1)[-1].strip()
        if line:
            out.append(line)
    return out


def error_lines(text: str) -> list[str]:
    return [ln for ln in stderr_lines(text) if ln.startswith("error:")]


def save_character(path: Path, *, old_action: bool = False, **kwargs) -> Path:
    """Build a skinned test character in an empty scene and write it with Blender's exporter."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, mesh = rigs.build_character(resolution=0.5, **kwargs)
    if old_action:  # an action of the user's that a retarget must keep
        pb = arm.pose.bones[arm.data.bones[0].name]
        pb.keyframe_insert("location", frame=1)
        pb.location = (0.0, 0.1, 0.0)
        pb.keyframe_insert("location", frame=10)
        pb.location = (0.0, 0.0, 0.0)
        arm.animation_data.action.name = "idle"
    write_scene(path, [arm, mesh])
    return path


def write_scene(path: Path, objects) -> None:
    import bpy

    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob in objects)
    bpy.context.view_layer.objects.active = objects[0]
    suffix = path.suffix
    if suffix == ".glb":
        bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", use_selection=True)
    elif suffix == ".fbx":
        bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, add_leaf_bones=False)
    elif suffix == ".blend":
        bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    else:
        raise ValueError(suffix)
    assert path.is_file()


def scene_fps() -> float:
    import bpy

    r = bpy.context.scene.render
    return r.fps / r.fps_base


def import_armature(path: Path, role: str = "source"):
    """Reset the scene and import ``path`` with the project's importer; the picked armature."""
    import bpy

    from r2et_blender.blender import file_io

    bpy.ops.wm.read_homefile(use_empty=True)
    return file_io.pick_armature(file_io.import_file(path), role=role, path=path)


def action_span(arm) -> tuple[float, float]:
    """(first frame, duration in seconds) of the armature's action at the scene's frame rate."""
    start, end = arm.animation_data.action.frame_range
    return float(start), float(end - start) / scene_fps()


def joint_positions(arm, times) -> np.ndarray:
    """World positions of the 22 canonical joints (NaN where missing) at ``times`` seconds after
    the first key of the armature's action; (T, 22, 3)."""
    import bpy

    from r2et_blender.blender import scene_reader
    from r2et_blender.core.mapping import detect_mapping

    joints = detect_mapping(scene_reader.bone_list(arm)).joints
    names = [joints.get(j) for j in S.JOINTS]
    start, _ = action_span(arm)
    fps = scene_fps()
    scene = bpy.context.scene
    out = np.full((len(times), len(names), 3), np.nan)
    for k, t in enumerate(times):
        f = start + t * fps
        whole = math.floor(f + 1e-6)
        scene.frame_set(whole, subframe=max(0.0, f - whole))
        mw = np.array(arm.matrix_world)
        for j, n in enumerate(names):
            if n is not None:
                out[k, j] = (mw @ np.r_[np.array(arm.pose.bones[n].head), 1.0])[:3]
    return out


def segment_directions(pos: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for name, (a, b) in SEGMENTS.items():
        v = pos[:, b] - pos[:, a]
        out[name] = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return out


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def check_motion(pos: np.ndarray, ref: np.ndarray, what: str) -> None:
    """``pos`` (a result, re-imported) follows ``ref`` (the source clip) at ``TIMES``: world bone
    directions, a real root translation in the same directions, moving arms."""
    da, db = segment_directions(pos), segment_directions(ref)
    for name in SEGMENTS:
        err = angles(da[name], db[name])
        assert np.median(err) < 3.0 and err.max() < 10.0, \
            f"{what}: {name} off by median {np.median(err):.2f}°, max {err.max():.2f}°"
    # Root motion: the hips' displacement is the source's, scaled (Copy scales by height).
    d_res = pos[:, 0] - pos[0, 0]
    d_src = ref[:, 0] - ref[0, 0]
    assert np.ptp(d_src, axis=0).max() > 0.02  # the clip itself moves its hips by centimetres
    scale = float((d_res * d_src).sum() / (d_src * d_src).sum())
    assert 0.5 < scale < 2.0, f"{what}: the hips do not translate like the source's (scale {scale:.3f})"
    resid = np.linalg.norm(d_res - scale * d_src, axis=-1).max()
    assert resid < 0.01, f"{what}: hips trajectory off by {resid * 100:.1f} cm"
    # The arms move (bye: waving): some arm segment turns by tens of degrees over the clip.
    turn = max(angles(da[n][:, None], da[n][None, :]).max() for n in ARM_SEGMENTS)
    assert turn > 20.0, f"{what}: the arms hardly move ({turn:.1f}°)"


# ----------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="session")
def clip(bandai_clip) -> Path:
    return bandai_clip(CLIP)


@pytest.fixture(scope="session")
def clip_samples(clip):
    """The source clip's canonical joints at ``TIMES`` and its duration (s)."""
    arm = import_armature(clip)
    _, duration = action_span(arm)
    return SimpleNamespace(pos=joint_positions(arm, TIMES), duration=duration)


@pytest.fixture(scope="session")
def characters(tmp_path_factory) -> SimpleNamespace:
    """Target characters in three formats and three conventions (skinned meshes)."""
    d = tmp_path_factory.mktemp("characters")
    return SimpleNamespace(
        glb=save_character(d / "mixamo.glb", convention="mixamo", rest="T", prefix="mixamorig:"),
        fbx=save_character(d / "unreal.fbx", convention="ue", rest="A", height=1.9, units="cm"),
        blend=save_character(d / "rigify.blend", convention="rigify", rest="A", height=1.55, y_up=True,
                             old_action=True),
    )


@pytest.fixture(scope="session")
def retargeted(clip, characters, tmp_path_factory):
    """``retargeted(fmt)``: the clip retargeted onto the .glb character as a .{fmt} file (cached)."""
    d = tmp_path_factory.mktemp("retargeted")
    cache: dict[str, Path] = {}

    def get(fmt: str) -> Path:
        if fmt not in cache:
            out = d / f"bye_mixamo.{fmt}"
            assert run_cli("retarget", "--source", clip, "--target", characters.glb, "--out", out,
                           "--fps", FPS, "-m", "copy", "-q") == 0
            assert out.is_file()
            cache[fmt] = out
        return cache[fmt]

    return get


# ----------------------------------------------------------------------------------------------
# outputs


def test_blend_output_has_new_action_and_keeps_old_one(clip, characters, clip_samples, tmp_path):
    import bpy

    out = tmp_path / "bye_rigify.blend"
    assert run_cli("retarget", "-s", clip, "-t", characters.blend, "-o", out, "--fps", FPS, "-m", "copy", "-q") == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert scene_fps() == pytest.approx(30.0, abs=1e-3)  # the clip's rate
    arm = bpy.data.objects["rigify_A"]
    action = arm.animation_data.action
    assert action.name != "idle" and "bye" in action.name
    old = bpy.data.actions["idle"]
    assert old.use_fake_user and old.users >= 1
    start, end = action.frame_range
    assert (start, end) == pytest.approx((1.0, CLIP_FRAMES), abs=0.01)
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, CLIP_FRAMES)
    _, duration = action_span(arm)
    assert duration == pytest.approx(clip_samples.duration, abs=0.05)
    check_motion(joint_positions(arm, TIMES), clip_samples.pos, "blend")


@pytest.mark.parametrize("fmt", ["fbx", "glb", "bvh"])
def test_output_format_round_trip(retargeted, clip_samples, fmt):
    path = retargeted(fmt)
    arm = import_armature(path)
    # Durations by time: a glTF file arrives in a 24 fps scene with keys at fractional frames.
    _, duration = action_span(arm)
    assert duration == pytest.approx(clip_samples.duration, abs=1.5 / scene_fps())
    if fmt == "bvh":
        text = path.read_text()
        assert re.search(r"^Frames:\s*(\d+)", text, re.M).group(1) == str(CLIP_FRAMES)
        assert re.search(r"^ROOT mixamorig:Hips", text, re.M)
    check_motion(joint_positions(arm, TIMES), clip_samples.pos, fmt)


def test_bvh_output_is_y_up(retargeted):
    """Blender's BVH exporter writes the armature's Z-up data space; the output must be a standard
    Y-up BVH (head above hips along +Y in the file's rest offsets)."""
    text = retargeted("bvh").read_text()
    offsets = {}
    for name, x, y, z in re.findall(r"(?:ROOT|JOINT) (\S+)\s*\{\s*OFFSET (\S+) (\S+) (\S+)", text):
        offsets[name] = np.array([float(x), float(y), float(z)])
    spine = offsets["mixamorig:Spine"]
    assert spine[1] > 0.05 and abs(spine[2]) < 0.03, spine


@pytest.mark.parametrize("target", ["fbx", "blend"])
def test_target_formats(clip, characters, clip_samples, tmp_path, target):
    out = tmp_path / f"out_{target}.glb"
    assert run_cli("retarget", "-s", clip, "-t", getattr(characters, target), "-o", out,
                   "--fps", FPS, "-m", "copy", "-q") == 0
    arm = import_armature(out)
    check_motion(joint_positions(arm, TIMES), clip_samples.pos, f"{target} target")


# ----------------------------------------------------------------------------------------------
# sources


def test_gltf_source_is_read_by_time(retargeted):
    """Pitfall: the glTF importer keeps the scene at 24 fps and converts 30 fps key times."""
    import bpy

    from r2et_blender.blender import file_io

    bpy.ops.wm.read_homefile(use_empty=True)
    assert scene_fps() == 24.0
    arm = file_io.pick_armature(file_io.import_file(retargeted("glb")), role="source")
    assert scene_fps() == 24.0
    from bpy_extras import anim_utils

    action = arm.animation_data.action
    bag = anim_utils.action_get_channelbag_for_slot(action, arm.animation_data.action_slot)
    fc = next(fc for fc in bag.fcurves if "Hips" in fc.data_path and fc.data_path.endswith("location"))
    xs = np.empty(2 * len(fc.keyframe_points))
    fc.keyframe_points.foreach_get("co", xs)
    xs = xs[0::2]
    assert len(xs) >= CLIP_FRAMES - 1
    assert np.any(np.abs(xs - np.round(xs)) > 0.1)  # fractional frames
    assert (xs[-1] - xs[0]) / 24.0 == pytest.approx((CLIP_FRAMES - 1) / 30.0, abs=0.05)


@pytest.mark.parametrize("source", ["glb", "fbx", "blend"])
def test_source_formats(retargeted, characters, clip_samples, tmp_path, source):
    """Motion from .glb / .fbx / .blend files (the clip, retargeted once) onto another character."""
    import bpy

    src = retargeted(source)
    out = tmp_path / f"from_{source}.blend"
    assert run_cli("retarget", "-s", src, "-t", characters.fbx, "-o", out, "--fps", FPS, "-m", "copy", "-q") == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    arm = bpy.data.objects["ue_A"]
    action = arm.animation_data.action
    from bpy_extras import anim_utils

    bag = anim_utils.action_get_channelbag_for_slot(action, arm.animation_data.action_slot)
    fc = next(fc for fc in bag.fcurves if fc.data_path == 'pose.bones["pelvis"].location')
    # --fps 10 over 10.9 s: 110 samples whatever the source's scene rate (24 fps for glTF).
    assert len(fc.keyframe_points) == int(round(clip_samples.duration * FPS)) + 1
    _, duration = action_span(arm)
    assert duration == pytest.approx(clip_samples.duration, abs=0.05)
    check_motion(joint_positions(arm, TIMES), clip_samples.pos, f"{source} source")
