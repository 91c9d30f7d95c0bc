"""The demo command (embedded default) and the contact sheet renderer."""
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


def test_demo_writes_blend_glb_and_a_contact_sheet(character_files, tmp_path):
    import bpy

    from r2et_blender.demo import run_demo

    res = run_demo(tmp_path, performer=str(character_files["slim"]), target=str(character_files["bulky"]))
    assert res.method == "copy" and "Copy" in res.note
    assert res.blend.is_file() and res.glb.is_file() and res.sheet.is_file()
    img = bpy.data.images.load(str(res.sheet))
    px = np.array(img.pixels[:]).reshape(img.size[1], img.size[0], 4)
    assert img.size[0] > 3 * img.size[1]  # frames side by side
    assert px[..., :3].std() > 0.05  # something was drawn
    bpy.ops.wm.open_mainfile(filepath=str(res.blend))
    tgt = bpy.data.objects["result_bulky"]
    assert tgt.animation_data.action.name == "r2et_demo → result_bulky"
    assert bpy.data.objects["performer_slim"].animation_data.action.name == "r2et_demo"


def test_cli_demo_reports_missing_character(character_files, tmp_path, capsys):
    from r2et_blender.cli import main

    assert main(["demo", "--out", str(tmp_path), "--performer", str(character_files["slim"]),
                 "--target", "no_such_character", "--no-render"]) == 1
    assert "no_such_character" in capsys.readouterr().err
