"""Invariance through the command line, on real files: a Bandai Namco BVH written in other units
or far from the origin, and a target in centimetres or far away, give the same retargeted pose
(every joint within 0.1°) as the reference run; the root trajectory follows the target exactly.
Each output is read back through the one data path (evaluation.cli.load_file_motions).

The places stop at a kilometre here (the core's property tests, tests/test_invariance.py, go to
10⁴ m): Blender holds poses in float32, so at 10⁴ m its own pose matrices are good to about a
millimetre, and a BVH whose standing reference is found on a frame of its action inherits about
0.4° from that, Copy as much as R²ET."""
from __future__ import annotations

import re

import numpy as np
import pytest

from r2et_blender.core import quaternion as Q

from conftest import export_test_character

CLIP = "dataset-1_bye_feminine_001.bvh"
MAX_DEG = 0.1
EXTRA: list = []


def transformed_bvh(text: str, scale: float = 1.0, shift=(0.0, 0.0, 0.0)) -> str:
    """The same BVH in other units (every OFFSET and position channel × ``scale``) and moved by
    ``shift`` (in the new units, on the root's position channels). Expects every joint to carry
    six channels, positions first (the Bandai Namco layout)."""
    head, motion = text.split("MOTION", 1)
    head = re.sub(r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)",
                  lambda m: "OFFSET " + " ".join(repr(float(v) * scale) for v in m.groups()), head)
    assert set(re.findall(r"CHANNELS (\d)", head)) == {"6"}
    lines = motion.strip("\n").split("\n")
    frames = np.array([[float(v) for v in line.split()] for line in lines[2:]])
    frames = frames.reshape(len(frames), -1, 6)
    frames[..., :3] *= scale
    frames[:, 0, :3] += shift
    body = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in frames.reshape(len(frames), -1))
    return head + "MOTION\n" + "\n".join(lines[:2]) + "\n" + body + "\n"


@pytest.fixture(scope="module")
def inputs(bandai_clip, tmp_path_factory):
    folder = tmp_path_factory.mktemp("invariance_cli")
    text = bandai_clip(CLIP).read_text()
    lines = text.split("\n")
    cut = lines.index("MOTION")
    # the first 90 frames (3 s) keep the test short
    lines[cut + 1] = "Frames: 90"
    text = "\n".join(lines[:cut + 3 + 90]) + "\n"
    sources = {"ref": text, "metres": transformed_bvh(text, 0.01), "mm_far": transformed_bvh(text, 10.0, (1.0e6, 0.0, -5.0e5))}
    paths = {}
    for name, body in sources.items():
        paths[name] = folder / f"{name}.bvh"
        paths[name].write_text(body)
    targets = {"ref": export_test_character(folder / "t_ref.glb", width_scale=1.5),
               "x1000": _scaled_target(folder / "t_x1000.glb", 1000.0),
               "cm": export_test_character(folder / "t_cm.glb", width_scale=1.5, units="cm"),
               "far": export_test_character(folder / "t_far.glb", width_scale=1.5, location=(300.0, -40.0, 0.0))}
    return folder, paths, targets


def _scaled_target(path, scale: float):
    """The reference target with its armature object scaled ×``scale`` (the mesh, its child,
    with it), exported as it is: a rig whose object scale is far from 1."""
    import bpy

    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, mesh = rigs.build_character(width_scale=1.5)
    arm.scale = (scale, scale, scale)
    bpy.context.view_layer.update()
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob in (arm, mesh))
    bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True, export_format="GLB")
    return path


def _run(folder, source, target, name):
    from r2et_blender.evaluation import cli as bench_cli
    from r2et_blender.cli import main

    out = folder / f"out_{name}.blend"
    assert main(["retarget", "-s", str(source), "-t", str(target), "-o", str(out), "--fps", "15",
                 "--backend", "numpy", "-q", *EXTRA]) == 0
    return bench_cli.load_file_motions([out], fps=15.0)[0].motion


@pytest.fixture(scope="module")
def reference(inputs):
    folder, paths, targets = inputs
    return _run(folder, paths["ref"], targets["ref"], "ref")


@pytest.mark.parametrize("source,target", [("metres", "ref"), ("mm_far", "ref"), ("ref", "cm"), ("ref", "far"),
                                           ("ref", "x1000")])
def test_same_pose_from_other_units_and_places(inputs, reference, source, target):
    folder, paths, targets = inputs
    got = _run(folder, paths[source], targets[target], f"{source}_{target}")
    assert got.rotations.shape == reference.rotations.shape
    worst = float(np.degrees(Q.angle_between(got.rotations, reference.rotations)).max())
    assert worst < MAX_DEG, worst
    # the root's trajectory, relative to its first frame, is the reference's (in the target's size)
    rel, rel_ref = got.root_positions - got.root_positions[:1], reference.root_positions - reference.root_positions[:1]
    size = got.height / reference.height
    np.testing.assert_allclose(rel, rel_ref * size, atol=1e-3 * reference.height * size)
