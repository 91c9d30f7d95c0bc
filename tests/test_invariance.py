"""R²ET is invariant by construction (core/canonical.py): where the performer or the target stands,
how big its units are and which way the performer faces cannot change the retargeted pose, and the
root trajectory moves and scales exactly with the target. Runs the bundled weights on the numpy
backend, with every check, the contact step and the guard on, on synthetic bodies."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import canonical
from r2et_blender.core import quaternion as Q
from r2et_blender.core import skeleton
from r2et_blender.core.demo_motion import demo_motion
from r2et_blender.r2et.methods import NumpyR2ETMethod
from r2et_blender.core.root_motion import yaw_quaternion
from r2et_blender.core.types import Character, Motion
from r2et_blender.training.synthetic import synthetic_character

from pathlib import Path

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "r2et_cpu.npz"
MAX_DEG = 0.1


@pytest.fixture(scope="module")
def setup():
    if not WEIGHTS.exists():
        pytest.skip("no bundled R²ET weights")
    method = NumpyR2ETMethod.from_file(WEIGHTS)
    source = synthetic_character("thin", width=0.8, resolution=8).character()
    target = synthetic_character("broad", width=1.5, arm=1.15, resolution=8).character()
    motion = _every(demo_motion(source.offsets), 3, source)
    return method, motion, target, method.retarget(motion, target)


def _every(m: Motion, k: int, source: Character) -> Motion:
    return Motion(name=m.name, rotations=m.rotations[::k], root_positions=m.root_positions[::k], fps=m.fps / k,
                  offsets=m.offsets, source=source)


def moved_character(ch: Character, scale: float = 1.0, shift=(0.0, 0.0, 0.0)) -> Character:
    """``ch`` scaled about the origin and moved (float64 vertices: the scene reader's precision)."""
    off = ch.offsets * scale
    off[0] += shift
    verts = None if ch.vertices is None else np.asarray(ch.vertices, np.float64) * scale + shift
    return Character(name=ch.name, offsets=off, present=ch.present, vertices=verts, faces=ch.faces,
                     weights=ch.weights)


def moved_motion(m: Motion, scale: float = 1.0, shift=(0.0, 0.0, 0.0), yaw_deg: float = 0.0) -> Motion:
    """The same performance scaled, turned about the vertical through the origin and moved;
    its performer's body scaled and moved with it (the T-pose body keeps facing +Z)."""
    yq = yaw_quaternion(np.radians(yaw_deg))
    rot = m.rotations.copy()
    rot[:, 0] = Q.multiply(yq, rot[:, 0])
    off = m.offsets * scale
    off[0] += shift
    root = Q.rotate(yq, m.root_positions * scale) + shift
    src = None if m.source is None else moved_character(m.source, scale, shift)
    return Motion(name=m.name, rotations=rot, root_positions=root, fps=m.fps, offsets=off, source=src)


def max_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(Q.angle_between(a, b)).max())


def without_root(q: np.ndarray) -> np.ndarray:
    return q[:, 1:]


@pytest.mark.parametrize("shift", [(1.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 3.0, -40.0), (1.0e4, 0.0, 1.0e4), (1.0e6, 0.0, 0.0)])
def test_source_place_does_not_change_the_result(setup, shift):
    method, motion, target, ref = setup
    res = method.retarget(moved_motion(motion, shift=shift), target)
    assert max_angle_deg(res.rotations, ref.rotations) < MAX_DEG
    assert np.allclose(res.root_positions, ref.root_positions, atol=1e-6 * max(1.0, np.abs(shift).max()))


@pytest.mark.parametrize("scale", [0.001, 0.01, 100.0, 1000.0])
def test_source_scale_does_not_change_the_result(setup, scale):
    method, motion, target, ref = setup
    res = method.retarget(moved_motion(motion, scale=scale), target)
    assert max_angle_deg(res.rotations, ref.rotations) < MAX_DEG
    assert np.allclose(res.root_positions, ref.root_positions, atol=1e-7)


@pytest.mark.parametrize("scale,shift", [(0.001, (0, 0, 0)), (10.0, (0, 0, 0)), (1000.0, (0, 0, 0)),
                                         (1.0, (-7.0, 2.0, 5000.0)), (100.0, (30.0, 0.0, 0.0))])
def test_target_scale_and_place_move_only_the_root(setup, scale, shift):
    method, motion, target, ref = setup
    res = method.retarget(motion, moved_character(target, scale, shift))
    assert max_angle_deg(res.rotations, ref.rotations) < MAX_DEG
    assert np.allclose(res.root_positions, ref.root_positions * scale + np.asarray(shift, float),
                       atol=1e-6 * max(scale, 1.0, np.abs(shift).max()))


@pytest.mark.parametrize("scale", [0.01, 1000.0])
def test_both_scaled_together(setup, scale):
    method, motion, target, ref = setup
    res = method.retarget(moved_motion(motion, scale=scale), moved_character(target, scale))
    assert max_angle_deg(res.rotations, ref.rotations) < MAX_DEG
    assert np.allclose(res.root_positions, ref.root_positions * scale, atol=1e-6 * max(scale, 1.0))


@pytest.mark.parametrize("yaw", [37.0, 90.0, 180.0, -135.0])
def test_performer_facing_turns_only_the_root(setup, yaw):
    """A performance turned about the vertical gives the same pose below the root, and the root
    turned by the same yaw."""
    method, motion, target, ref = setup
    res = method.retarget(moved_motion(motion, yaw_deg=yaw), target)
    assert max_angle_deg(without_root(res.rotations), without_root(ref.rotations)) < MAX_DEG
    yq = yaw_quaternion(np.radians(yaw))
    assert max_angle_deg(res.rotations[:, 0], Q.multiply(yq, ref.rotations[:, 0])) < MAX_DEG


def test_normalised_form():
    """Every skeleton is seen at the reference height with its hips above the origin, and a
    scaled or moved copy has the same normalised form."""
    ch = synthetic_character("c", scale=1.3, resolution=8).character()
    off = canonical.offsets(ch.offsets)
    assert skeleton.height(off) == pytest.approx(canonical.REFERENCE_HEIGHT_M)
    assert off[0, 0] == 0.0 and off[0, 2] == 0.0
    moved = moved_character(ch, 250.0, (3.0, -2.0, 9.0))
    assert np.allclose(canonical.offsets(moved.offsets), off, atol=1e-12)
    a, b = canonical.character(ch), canonical.character(moved)
    assert np.allclose(a.vertices, b.vertices, atol=1e-5)
    with pytest.raises(Exception, match="no height"):
        canonical.offsets(np.zeros((skeleton.NUM_JOINTS, 3)))
