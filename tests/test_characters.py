"""The bundled characters (assets/characters/): each file reads through the project's scene
reader as a complete Mixamo humanoid with a skinned mesh, its card's measurements hold, the cast
spans the body shapes the project needs, and the builder reproduces a character from its card."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from r2et_blender.assets import cards as cards_mod
from r2et_blender.core import skeleton

CHARACTERS_DIR = cards_mod.CHARACTERS_DIR
CARDS = cards_mod.load_cards(CHARACTERS_DIR)
BY_NAME = {c["name"]: c for c in CARDS}
MAX_TOTAL_BYTES = 40 * 1024 * 1024


@dataclass
class Loaded:
    """What a test needs from one imported character (read once per module)."""

    character: object
    bone_names: list[str]
    bone_heads: np.ndarray
    """(B, 3) armature bones' rest heads in Blender world coordinates."""
    vertices: np.ndarray
    """(V, 3) mesh vertices in Blender world coordinates."""
    influences: np.ndarray
    """(V,) number of bone groups with a positive weight per vertex."""


def _read(path: Path) -> Loaded:
    import bpy

    from r2et_blender.blender import file_io, scene_reader

    bpy.ops.wm.read_homefile(use_empty=True)
    objects = file_io.import_file(path)
    arm = file_io.pick_armature(objects, role="target", path=path)
    character = scene_reader.read_character(arm)
    meshes = scene_reader.skinned_meshes(arm)
    assert len(meshes) == 1, f"{path.name}: {len(meshes)} skinned meshes"
    mesh = meshes[0]
    world = np.array(mesh.matrix_world)
    n = len(mesh.data.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    mesh.data.vertices.foreach_get("co", co)
    vertices = np.c_[co.reshape(n, 3), np.ones(n)] @ world.T
    influences = np.array([sum(1 for g in v.groups if g.weight > 0.0) for v in mesh.data.vertices])
    arm_world = np.array(arm.matrix_world)
    heads = np.array([arm_world @ np.r_[np.array(b.head_local), 1.0] for b in arm.data.bones])
    return Loaded(character=character, bone_names=[b.name for b in arm.data.bones],
                  bone_heads=heads[:, :3], vertices=vertices[:, :3], influences=influences)


@pytest.fixture(scope="module")
def loaded() -> dict[str, Loaded]:
    import bpy

    out = {c["name"]: _read(CHARACTERS_DIR / c["file"]) for c in CARDS}
    bpy.ops.wm.read_homefile(use_empty=True)
    return out


# --- the folder -------------------------------------------------------------------------------

def test_every_card_has_its_file_and_every_file_its_card():
    assert CARDS, f"no character cards in {CHARACTERS_DIR}"
    glbs = {p.stem for p in CHARACTERS_DIR.glob("*.glb")}
    assert glbs == set(BY_NAME), f"files without cards: {glbs - set(BY_NAME)}; cards without files: {set(BY_NAME) - glbs}"
    for card in CARDS:
        assert card["file"] == f"{card['name']}.glb"


def test_total_size_within_budget():
    total = sum(p.stat().st_size for p in CHARACTERS_DIR.iterdir() if p.is_file())
    assert total <= MAX_TOTAL_BYTES, f"the characters take {total / 2**20:.1f} MiB (budget 40 MiB)"


def test_cards_record_licence_origin_and_build():
    for card in CARDS:
        assert card["licence"].startswith("CC0-1.0 body model data by NAVER Labs (anny"), card["name"]
        assert card["anny"]["rig"] == "mixamo" and card["anny"]["version"], card["name"]
        assert set(card["measured"]) >= {"height_m", "torso_width_ratio", "vertices", "faces"}, card["name"]
        assert card["description"].strip(), card["name"]


def test_readme_states_licence_and_lists_the_cast():
    text = (CHARACTERS_DIR / "README.md").read_text(encoding="utf-8")
    assert "CC0-1.0" in text and "anny" in text and "build_characters" in text
    for name in BY_NAME:
        assert f"`{name}`" in text, f"{name} is missing from the README's table"
    assert text == cards_mod.readme_text(CARDS), ("README.md is stale (it is generated from the cards): "
                                                 "python -m r2et_blender.assets.build_characters --readme-only")


# --- the cast ---------------------------------------------------------------------------------

def test_splits_have_enough_characters_and_span_the_torso_widths():
    for split, least in (("train", 8), ("val", 4)):
        members = [c for c in CARDS if c["split"] == split]
        assert len(members) >= least, f"{split}: {len(members)} characters, at least {least} needed"
        ratios = [c["measured"]["torso_width_ratio"] for c in members]
        assert min(ratios) <= 0.18 and max(ratios) >= 0.34, f"{split} spans {min(ratios):.3f}..{max(ratios):.3f}"
        genders = {c["phenotype"]["gender"] for c in members}
        assert {0.0, 1.0} <= genders, f"{split} needs men (gender 0) and women (gender 1)"


def test_cast_covers_the_body_kinds():
    ph = [c["phenotype"] for c in CARDS]
    assert any(p["muscle"] >= 0.9 for p in ph), "no muscular character"
    assert any(p["age"] >= 0.86 for p in ph), "no elderly character"
    assert any(0.5 <= p["age"] <= 0.7 for p in ph), "no teenage character"
    heights = [c["measured"]["height_m"] for c in CARDS]
    assert max(heights) >= 1.95 and min(heights) <= 1.45, f"heights {min(heights):.2f}..{max(heights):.2f} m"


def test_at_least_two_a_pose_rests():
    assert sum(c["rest"] == "A" for c in CARDS) >= 2
    assert sum(c["rest"] == "T" for c in CARDS) >= 2


# --- each character through the scene reader -------------------------------------------------

@pytest.mark.parametrize("name", sorted(BY_NAME))
def test_character_reads_as_a_complete_skinned_humanoid(loaded, name):
    item, card = loaded[name], BY_NAME[name]
    ch = item.character
    assert ch.rig.preset == "mixamo"
    assert ch.present.all(), [j for j, p in zip(skeleton.JOINTS, ch.present) if not p]
    assert ch.rig.reference == "rest"
    assert ch.has_mesh
    np.testing.assert_allclose(ch.weights.sum(axis=1), 1.0, atol=1e-5)
    assert (item.influences >= 1).all(), f"{int((item.influences == 0).sum())} vertices without weights"
    assert item.influences.max() <= 4
    assert all(":" not in n and "|" not in n for n in item.bone_names), "bone names carry a prefix"
    assert set(skeleton.JOINTS) <= set(item.bone_names)
    assert len(ch.vertices) == card["measured"]["vertices"]
    assert len(ch.faces) == card["measured"]["faces"]


@pytest.mark.parametrize("name", sorted(BY_NAME))
def test_measurements_agree_with_the_card(loaded, name):
    ch, card = loaded[name].character, BY_NAME[name]
    got = cards_mod.body_measurements(ch.vertices, ch.weights)
    want = card["measured"]
    assert got["height_m"] == pytest.approx(want["height_m"], rel=0.01)
    assert got["torso_width_ratio"] == pytest.approx(want["torso_width_ratio"], rel=0.01)


@pytest.mark.parametrize("name", sorted(BY_NAME))
def test_placement_and_rest_pose(loaded, name):
    """Metres, feet on the floor, facing -Y, left at +X; T-pose arms horizontal, A-pose ~45° down."""
    item, card = loaded[name], BY_NAME[name]
    v = item.vertices
    assert abs(v[:, 2].min()) < 1e-3, "feet are not on the floor"
    assert 1.2 < np.ptp(v[:, 2]) < 2.3, "not a human height in metres"
    head = {n: item.bone_heads[i] for i, n in enumerate(item.bone_names)}
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        assert sign * head[side + "Arm"][0] > 0.1 and sign * head[side + "UpLeg"][0] > 0.0, "left is not +X"
        assert head[side + "ToeBase"][1] < head[side + "Foot"][1], "not facing -Y"
        upper = head[side + "ForeArm"] - head[side + "Arm"]
        down = np.degrees(np.arctan2(-upper[2], np.hypot(upper[0], upper[1])))
        if card["rest"] == "T":
            assert abs(down) < 3.0, f"{side} upper arm {down:.1f}° from horizontal in a T-pose"
        else:
            assert 35.0 < down < 55.0, f"{side} upper arm {down:.1f}° down in an A-pose"


# --- the builder --------------------------------------------------------------------------------

def _mesh_and_bones(path: Path) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    item = _read(path)
    return item.vertices, np.asarray(item.character.faces), item.bone_names, item.bone_heads


def test_builder_reproduces_a_bundled_character(tmp_path):
    """Rebuild the smallest character from its card and compare it with the bundled file.

    Needs anny (the ``assets`` extras). anny caches its model data in ``$ANNY_CACHE_DIR`` or
    ``~/.cache/anny`` (not under the hermetic ``XDG_CACHE_HOME``): about a minute and 1.1 GB the
    first time on a machine, seconds afterwards.
    """
    try:
        import anny  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"anny is not installed ({exc}); pip install -e '.[assets]' to rebuild characters")
    card = min(CARDS, key=lambda c: ((CHARACTERS_DIR / c["file"]).stat().st_size, c["name"]))
    name = card["name"]
    start = time.perf_counter()
    run = subprocess.run(
        [sys.executable, "-m", "r2et_blender.assets.build_characters", "--only", name, "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900, env=dict(os.environ),
    )
    elapsed = time.perf_counter() - start
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    print(f"rebuilt {name} in {elapsed:.1f} s")

    rebuilt = cards_mod.load_card(tmp_path / f"{name}.json")
    for key in ("vertices", "faces", "bones"):
        assert rebuilt["measured"][key] == card["measured"][key], key
    for key in ("height_m", "torso_width_m", "torso_width_ratio"):
        assert rebuilt["measured"][key] == pytest.approx(card["measured"][key], abs=2e-4), key

    v_new, f_new, names_new, heads_new = _mesh_and_bones(tmp_path / f"{name}.glb")
    v_old, f_old, names_old, heads_old = _mesh_and_bones(CHARACTERS_DIR / card["file"])
    assert v_new.shape == v_old.shape and f_new.shape == f_old.shape
    assert np.abs(v_new - v_old).max() <= 1e-4
    # A quad whose two diagonals tie may be split the other way on another machine: the
    # differing triangles must be few and use the same vertices (the same quads).
    diff = np.flatnonzero((f_new != f_old).any(axis=1))
    assert len(diff) <= 0.001 * len(f_old), len(diff)
    assert set(np.unique(f_new[diff])) == set(np.unique(f_old[diff]))
    assert names_new == names_old
    assert np.abs(heads_new - heads_old).max() <= 1e-4
