"""The demo command (embedded default), the contact sheet renderer and, with R²ET, the README
figures (before/after, balance sweep). No trained weights ship: a randomly initialised R²ET
(exported for the numpy backend) stands in for them."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import demo_motion as D


def test_demo_motion_is_well_formed():
    offsets = np.zeros((22, 3))
    offsets[0] = (0, 0.95, 0)
    for j in range(1, 22):
        offsets[j] = 0.1 * np.eye(3)[1] if j <= 5 else 0.1 * np.eye(3)[0]
    m = D.demo_motion(offsets)
    assert m.num_frames > 200 and m.fps == 30
    assert np.allclose(np.linalg.norm(m.rotations, axis=-1), 1)
    # Smooth: no rotation jumps above 20° between frames.
    from r2et_blender.core import quaternion as Q

    step = np.degrees(Q.angle_between(m.rotations[1:], m.rotations[:-1]))
    assert step.max() < 20
    # It walks forward (+Z) and then stays.
    assert m.root_positions[-1, 2] - m.root_positions[0, 2] > 1.0


@pytest.fixture(scope="module")
def character_files(tmp_path_factory):
    from conftest import export_test_character

    out = tmp_path_factory.mktemp("demo_chars")
    return {"slim": export_test_character(out / "slim.glb", convention="mixamo", rest="T", height=1.65, width_scale=0.85),
            "bulky": export_test_character(out / "bulky.glb", convention="mixamo", rest="A", height=1.8, width_scale=1.6)}


@pytest.fixture
def no_r2et(monkeypatch):
    """As on a machine without R²ET weights (whatever ships in models/)."""
    from r2et_blender.core import methods
    from r2et_blender.r2et.variants import R2ET_VARIANTS

    methods.available_methods()  # R²ET registers on the registry's first use
    for name in R2ET_VARIANTS:
        monkeypatch.delitem(methods._REGISTRY, name, raising=False)


@pytest.fixture(scope="module")
def random_weights(random_r2et_npz):
    return random_r2et_npz


@pytest.fixture
def random_r2et(random_weights):
    from r2et_blender.core import methods

    assert methods.set_backend("auto", weights_file=random_weights) == "numpy"
    yield random_weights
    methods.set_backend("auto")


def _pixels(path):
    import bpy

    img = bpy.data.images.load(str(path))
    try:
        return np.array(img.pixels[:]).reshape(img.size[1], img.size[0], 4)[::-1]  # top row first
    finally:
        bpy.data.images.remove(img)


def test_demo_writes_blend_glb_and_a_contact_sheet(character_files, tmp_path, no_r2et):
    import bpy

    from r2et_blender.demo import run_demo

    res = run_demo(tmp_path, performer=str(character_files["slim"]), target=str(character_files["bulky"]))
    assert res.method == "copy" and "Copy" in res.note
    assert res.blend.is_file() and res.glb.is_file() and res.sheet.is_file()
    # Copy only: no figures.
    assert res.figures == {} and res.readme_images == {}
    assert not (tmp_path / "before_after.png").exists() and not (tmp_path / "balance_sweep.png").exists()
    img = bpy.data.images.load(str(res.sheet))
    px = np.array(img.pixels[:]).reshape(img.size[1], img.size[0], 4)
    assert img.size[0] > 3 * img.size[1]  # frames side by side
    assert px[..., :3].std() > 0.05  # something was drawn
    bpy.ops.wm.open_mainfile(filepath=str(res.blend))
    tgt = bpy.data.objects["result_bulky"]
    assert tgt.animation_data.action.name == "r2et_demo → result_bulky"
    assert bpy.data.objects["performer_slim"].animation_data.action.name == "r2et_demo"


def test_demo_with_r2et_renders_the_readme_figures(character_files, tmp_path, random_r2et):
    import bpy

    from r2et_blender.demo import SWEEP, run_demo

    panel = 96
    docs = tmp_path / "docs" / "images"
    res = run_demo(tmp_path / "out", performer=str(character_files["slim"]), target=str(character_files["bulky"]),
                   readme_images=docs, figure_panel=panel)
    assert res.method == "r2et" and res.note == ""
    assert res.blend.is_file() and res.glb.is_file() and res.sheet.is_file()  # as before
    assert set(res.figures) == {"before_after", "balance_sweep"}
    for key, path in res.figures.items():
        assert path.parent == tmp_path / "out" and path.stat().st_size > 0
        copy = res.readme_images[key]
        assert copy == docs / path.name and copy.read_bytes() == path.read_bytes()
    assert not any(p.name.startswith(".") for p in (tmp_path / "out").iterdir())  # no work folders left

    # before/after: 3 poses (rows) x performer, Copy, R²ET (columns), one labelled panel each.
    ba = _pixels(res.figures["before_after"])
    assert ba.shape[:2] == (3 * panel, 3 * panel)
    assert ba[..., :3].std() > 0.05
    tiles = [ba[r * panel:(r + 1) * panel, c * panel:(c + 1) * panel, :3] for r in range(3) for c in range(3)]
    for t in tiles:
        assert (t.min(axis=-1) < 0.9).mean() > 0.02, "every panel shows a character"
    # Copy and R²ET differ (a random model moves the limbs), the performer's rows differ by pose.
    assert np.abs(tiles[1] - tiles[2]).mean() > 0.005
    assert np.abs(tiles[0] - tiles[3]).mean() > 0.002

    # Balance sweep: w = 0, learned, w = 1 side by side, from the real re-blend of the result.
    sw = _pixels(res.figures["balance_sweep"])
    height = round(panel * 1.1)
    assert sw.shape[:2] == (height, 3 * panel) and len(SWEEP) == 3
    body = slice(int(0.25 * height), height)  # below the two-line labels
    semantic, learned, shape = (sw[body, c * panel:(c + 1) * panel, :3] for c in range(3))
    assert (semantic.min(axis=-1) < 0.9).mean() > 0.02
    assert np.abs(semantic - shape).mean() > 0.002, "w = 0 and w = 1 must pose the character differently"
    assert np.abs(semantic - learned).max() > 0.1 and np.abs(shape - learned).max() > 0.1

    # The saved demo (and its result action) is untouched by the figures' copies.
    bpy.ops.wm.open_mainfile(filepath=str(res.blend))
    assert not any(o.name.startswith("figure_") for o in bpy.data.objects)
    assert bpy.data.objects["result_bulky"].animation_data.action["r2et_method"] == "r2et"


def test_preset_settings_are_the_buttons(random_r2et):
    """The sweep's settings are the panel buttons' blend (core.blend), per joint."""
    from r2et_blender.blender import balance
    from r2et_blender.core import blend as blend_mod
    from r2et_blender.core import skeleton
    from r2et_blender.demo import preset_settings

    t = 5
    rng = np.random.default_rng(0)
    cache = type("C", (), {"num_frames": t, "strength": 0.8})()
    q_sem, q_shape = rng.normal(size=(2, t, 22, 4))
    q_sem, q_shape = (q / np.linalg.norm(q, axis=-1, keepdims=True) for q in (q_sem, q_shape))
    w = rng.uniform(size=(t, 22))
    shape = list(blend_mod.BALANCE_JOINTS)
    for preset, expected_t in (("semantics", 0.0), ("shape", 1.0), ("learned", None)):
        s = preset_settings(cache, preset)
        assert s.weights.shape == (t, 22) and s.fixed.shape == (t, 22) and s.strength.shape == (t,)
        got = blend_mod.blend_numpy_per_frame(q_sem, q_shape, w, s.strength, s.weights, s.fixed)
        want = blend_mod.blend_numpy_per_frame(q_sem, q_shape, w, np.full(t, 0.8), np.ones((t, 22)),
                                               np.zeros((t, 22), bool))
        if expected_t is not None:
            fixed, weights = np.zeros((t, 22), bool), np.ones((t, 22))
            fixed[:, shape], weights[:, shape] = True, expected_t  # the others stay learned, gain 1
            want = blend_mod.blend_numpy_per_frame(q_sem, q_shape, w, np.full(t, 0.8), weights, fixed)
        assert np.abs(got - want).max() < 1e-12, preset
    assert [skeleton.JOINTS[j] for j in shape] == list(balance.BALANCE_JOINTS)


def test_cli_demo_readme_images_need_r2et(tmp_path, capsys, no_r2et):
    from r2et_blender.cli import main

    assert main(["demo", "--out", str(tmp_path / "out"), "--readme-images", str(tmp_path / "docs")]) == 1
    err = capsys.readouterr().err
    assert "--readme-images needs R²ET" in err and "no R²ET weights yet" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "docs").exists()  # refused before any work
    assert main(["demo", "--out", str(tmp_path / "out"), "--weights", str(tmp_path / "none.npz")]) == 1
    assert "No R²ET weights file" in capsys.readouterr().err


def test_cli_demo_reports_missing_character(character_files, tmp_path, capsys):
    from r2et_blender.cli import main

    assert main(["demo", "--out", str(tmp_path), "--performer", str(character_files["slim"]),
                 "--target", "no_such_character", "--no-render"]) == 1
    assert "no_such_character" in capsys.readouterr().err
