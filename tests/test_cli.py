"""The command line: ``python -m r2et_blender ...`` and ``blender -c r2et ...`` (``cli_command.execute``).

Errors are exactly one ``error: <file>: ...`` line on stderr per failure with a non-zero exit code;
in a batch one bad file does not stop the others. Blender's importer chatter may go to stdout.
Format round trips are in ``test_file_formats.py``; this file reuses its helpers.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from r2et_blender.paths import REPO_ROOT
from test_file_formats import CLIP, FPS, error_lines, run_cli, save_character, stderr_lines, write_scene


def bundled_weights() -> bool:
    """Whether trained R²ET weights ship in models/ (then `auto` is R²ET, else Copy)."""
    models = REPO_ROOT / "models"
    return (models / "r2et_cpu.pt").is_file() or (models / "r2et_cpu.npz").is_file()


@pytest.fixture(scope="session")
def inputs(bandai_clip, tmp_path_factory) -> SimpleNamespace:
    """A real clip, a short copy of it, a character, and bad files of every kind."""
    import bpy

    d = tmp_path_factory.mktemp("cli_inputs")
    clip = bandai_clip(CLIP)
    ns = SimpleNamespace(clip=clip, dir=d)
    # A second good source: the clip cut to its first 40 frames (the header says how many).
    text = clip.read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip().splitlines()
    frames = [ln for ln in lines[2:] if ln.strip()][:40]
    ns.short = d / "short_bye.bvh"
    ns.short.write_text(head + "MOTION\nFrames: 40\n" + lines[1] + "\n" + "\n".join(frames) + "\n")
    ns.character = save_character(d / "hero.glb", convention="mixamo", rest="T")
    # Not a BVH at all.
    ns.corrupt = d / "broken.bvh"
    ns.corrupt.write_text("this is not a motion file\n")
    ns.unsupported = d / "motion.txt"
    ns.unsupported.write_text("HIERARCHY\n")
    ns.missing = d / "nowhere.bvh"
    # A file without armature: a mesh only.
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    ns.no_armature = d / "cube.glb"
    write_scene(ns.no_armature, [bpy.context.active_object])
    # A source without animation: the (static) character itself, as FBX.
    ns.static = save_character(d / "static.fbx", convention="ue", rest="T")
    # A target that is no humanoid: a 3-bone chain.
    bpy.ops.wm.read_homefile(use_empty=True)
    arm = bpy.data.objects.new("chain", bpy.data.armatures.new("chain"))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(3):
        eb = arm.data.edit_bones.new(f"bone{i}")
        eb.head, eb.tail, eb.parent = (0, 0, i), (0, 0, i + 1), parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    ns.chain = d / "chain.blend"
    write_scene(ns.chain, [arm])
    return ns


def _retarget(capsys, *args):
    code = run_cli("retarget", *args)
    cap = capsys.readouterr()
    return code, cap.err


def _single_error(err: str, name: str) -> str:
    """The run failed with exactly one line on stderr: the error, naming the file."""
    lines = stderr_lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert name in lines[0], lines[0]
    assert "Traceback" not in err
    return lines[0]


# ----------------------------------------------------------------------------------------------
# retarget: success, batch, output paths


def test_single_retarget_writes_output(inputs, tmp_path, capsys):
    out = tmp_path / "result.glb"
    code, err = _retarget(capsys, "--source", inputs.short, "--target", inputs.character, "--out", out,
                          "--method", "copy", "--fps", FPS)
    assert code == 0, err
    assert out.is_file() and out.stat().st_size > 1000
    assert error_lines(err) == []
    assert any("short_bye.bvh" in ln and str(out) in ln for ln in stderr_lines(err))


def test_batch_one_bad_file_does_not_stop_the_others(inputs, tmp_path, capsys):
    out = tmp_path / "res_{source}.blend"
    code, err = _retarget(capsys, "-s", inputs.clip, inputs.corrupt, inputs.short, "-t", inputs.character,
                          "-o", out, "--fps", FPS, "-m", "copy_raw_root")
    assert code == 1
    written = sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".blend")
    assert written == sorted([f"res_{Path(CLIP).stem}.blend", "res_short_bye.blend"])
    errors = error_lines(err)
    assert len(errors) == 1 and errors[0].startswith("error: broken.bvh:"), err
    assert "not a BVH file" in errors[0]
    assert "Traceback" not in err
    assert "3/3" in err  # the progress bar got to the end


def test_the_checked_target_serves_the_first_clip(inputs, tmp_path, capsys, monkeypatch):
    """The target is imported once to check it; the first clip is retargeted onto that import (a
    single clip imports the target once), each later clip onto a fresh import, and a bad file
    before it leaves the checked target to the next good one. The keys match a batch's."""
    from r2et_blender.blender import file_io

    imports = []
    real = file_io.import_file
    monkeypatch.setattr(file_io, "import_file", lambda path, *a, **k: imports.append(Path(path).name) or real(path, *a, **k))
    one = tmp_path / "one.blend"
    code, err = _retarget(capsys, "-s", inputs.short, "-t", inputs.character, "-o", one, "--fps", FPS, "-m", "copy")
    assert code == 0, err
    assert imports.count(inputs.character.name) == 1
    imports.clear()
    out = tmp_path / "b_{source}.blend"
    code, err = _retarget(capsys, "-s", inputs.corrupt, inputs.short, inputs.clip, "-t", inputs.character, "-o", out,
                          "--fps", FPS, "-m", "copy")
    assert code == 1 and len(error_lines(err)) == 1
    assert imports.count(inputs.character.name) == 2       # checked (used by short_bye), then anew for the clip
    first, batched = _keys(one), _keys(tmp_path / "b_short_bye.blend")
    assert first.keys() == batched.keys() and len(first) > 20
    assert all(np.array_equal(first[k], batched[k]) for k in first)


def _keys(path: Path) -> dict:
    """Every F-curve's (frames, values) in a written .blend's retargeted action, by data path."""
    import bpy

    from balance_checks import _curves

    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.animation_data and o.animation_data.action)
    return {k: np.concatenate(v) for k, v in _curves(obj.animation_data.action, obj).items()}


def test_out_folder_and_format(inputs, tmp_path, capsys):
    out = tmp_path / "results"
    code, err = _retarget(capsys, "-s", inputs.short, "-t", inputs.character, "-o", out, "--format", "bvh",
                          "--fps", FPS, "-q")
    assert code == 0, err
    assert (out / "short_bye_hero.bvh").is_file()
    assert stderr_lines(err) == []  # -q: nothing but errors


def test_placeholder_without_suffix_takes_the_format(inputs, tmp_path, capsys):
    code, err = _retarget(capsys, "-s", inputs.short, "-t", inputs.character,
                          "-o", tmp_path / "{target}-{source}", "--format", "fbx", "--fps", FPS, "-q")
    assert code == 0, err
    assert (tmp_path / "hero-short_bye.fbx").is_file()


def test_out_file_with_several_sources_is_a_usage_error(inputs, tmp_path, capsys):
    code, err = _retarget(capsys, "-s", inputs.clip, inputs.short, "-t", inputs.character,
                          "-o", tmp_path / "one.blend")
    assert code == 2
    _single_error(err, "--out")
    assert not any(tmp_path.iterdir())


def test_same_output_for_several_sources_is_a_usage_error(inputs, tmp_path, capsys):
    code, err = _retarget(capsys, "-s", inputs.clip, inputs.short, "-t", inputs.character,
                          "-o", tmp_path / "{target}.glb")
    assert code == 2
    _single_error(err, "{source}")


@pytest.mark.parametrize("out, method, name", [("result.txt", "copy", "result.txt"),
                                               ("r.blend", "nope", "nope")], ids=["suffix", "method"])
def test_bad_options_are_usage_errors(inputs, tmp_path, capsys, out, method, name):
    code, err = _retarget(capsys, "-s", inputs.short, "-t", inputs.character, "-o", tmp_path / out,
                          "-m", method)
    assert code == 2
    _single_error(err, name)
    assert not any(tmp_path.iterdir())


def test_progress_without_tqdm(inputs, tmp_path, capsys, monkeypatch):
    """A stock Blender has no tqdm: plain [i/n] lines instead of the bar."""
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm -> ImportError
    code, err = _retarget(capsys, "-s", inputs.short, inputs.missing, "-t", inputs.character,
                          "-o", tmp_path, "--fps", FPS, "--no-extras")
    assert code == 1
    lines = stderr_lines(err)
    assert "[1/2] short_bye.bvh" in lines and "[2/2] nowhere.bvh" in lines
    assert len(error_lines(err)) == 1
    assert (tmp_path / "short_bye_hero.blend").is_file()


def test_missing_required_option_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        run_cli("retarget", "--source", "a.bvh")
    assert exc.value.code == 2
    assert "--target" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# one-line errors


@pytest.mark.parametrize("kind, words", [
    ("missing", "no such file"),
    ("unsupported", "unsupported input format"),
    ("corrupt", "not a BVH file (no HIERARCHY at line 1)"),  # checked before Blender's importer
    ("no_armature", "no armature"),
    ("static", "no animated armature"),
])
def test_bad_source_is_one_error_line(inputs, tmp_path, capsys, kind, words):
    src = getattr(inputs, kind)
    code, err = _retarget(capsys, "-s", src, "-t", inputs.character, "-o", tmp_path / "r.blend", "--fps", FPS)
    assert code == 1
    line = _single_error(err, src.name)
    assert words in line
    assert line.count(src.name) == 1  # named once, not "x.bvh: x.bvh: ..."
    assert not (tmp_path / "r.blend").exists()


@pytest.mark.parametrize("kind, words", [
    ("chain", "Cannot map rig"),
    ("no_armature", "no armature"),
    ("missing", "no such file"),
])
def test_bad_target_is_reported_once(inputs, tmp_path, capsys, kind, words):
    """A bad target fails every source: one line for it, not one per source."""
    tgt = getattr(inputs, kind)
    code, err = _retarget(capsys, "-s", inputs.clip, inputs.short, "-t", tgt, "-o", tmp_path, "--fps", FPS)
    assert code == 1
    line = _single_error(err, tgt.name)
    assert words in line
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------------------------
# other subcommands


def test_methods_lists_copy_and_copy_raw_root(capsys):
    assert run_cli("methods") == 0
    names = [ln.split()[0] for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert "copy" in names and "copy_raw_root" in names


def test_mapping_prints_preset_and_joints_and_saves(inputs, tmp_path, capsys):
    from r2et_blender.core import skeleton as S
    from r2et_blender.core.mapping import BoneMapping

    saved = tmp_path / "mapping.json"
    assert run_cli("mapping", inputs.clip, "--save", saved) == 0
    out = capsys.readouterr().out
    assert "preset: bandai_namco" in out
    rows = {ln.split()[0]: ln.split()[1] for ln in out.splitlines() if ln.startswith("  ")}
    assert rows["Hips"] == "Hips" and rows["LeftForeArm"] == "LowerArm_L"
    assert set(rows) == set(S.JOINTS)
    m = BoneMapping.load(saved)
    assert m.preset == "bandai_namco"
    assert m.joints == {j: b for j, b in rows.items() if b != "(missing)"}
    assert json.loads(saved.read_text())["joints"]["Hips"] == "Hips"


def test_mapping_errors(inputs, tmp_path, capsys):
    assert run_cli("mapping", inputs.chain) == 1
    _single_error(capsys.readouterr().err, "chain.blend")
    assert run_cli("mapping", inputs.clip, "--save", tmp_path / "no" / "such" / "dir.json") == 1
    _single_error(capsys.readouterr().err, "dir.json")


# ----------------------------------------------------------------------------------------------
# blender -c r2et


def test_cli_command_execute(inputs, tmp_path, capsys):
    from r2et_blender.blender import cli_command

    out = tmp_path / "via_blender.fbx"
    assert cli_command.execute(["retarget", "-s", str(inputs.short), "-t", str(inputs.character),
                                "-o", str(out), "--fps", str(FPS), "-q"]) == 0
    assert out.is_file()
    assert cli_command.execute(["--help"]) == 0
    assert "retarget" in capsys.readouterr().out
    assert cli_command.execute(["retarget"]) == 2  # argparse's usage error, no SystemExit
    assert "required" in capsys.readouterr().err
    assert cli_command.execute(["retarget", "-s", str(inputs.missing), "-t", str(inputs.character),
                                "-o", str(tmp_path / "x.blend")]) == 1
    _single_error(capsys.readouterr().err, inputs.missing.name)


# ----------------------------------------------------------------------------------------------
# a real process


def test_subprocess_batch(inputs, tmp_path):
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender_user")
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "r2et_blender", "retarget", "--source", str(inputs.short), str(inputs.corrupt),
         "--target", str(inputs.character), "--out", str(out), "--format", "glb", "--fps", str(FPS)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert (out / "short_bye_hero.glb").is_file()
    errors = error_lines(proc.stderr)
    assert len(errors) == 1 and errors[0].startswith("error: broken.bvh: not a BVH file"), proc.stderr
    assert "Traceback" not in proc.stderr  # Blender's traceback of the failed importer: stdout
    others = [ln for ln in stderr_lines(proc.stderr) if not ln.startswith("error:")]
    # Besides the error: the progress bar, one line per written file and the batch's summary.
    assert others[-1] == "1 of 2 written, 1 failed: broken.bvh", proc.stderr
    auto = "r2et" if bundled_weights() else "copy"  # what `auto` picks in a fresh process
    assert all("clip" in ln or ln.startswith(f"short_bye.bvh: {auto}:") for ln in others[:-1]), proc.stderr
    assert proc.stdout.strip() == "", proc.stdout  # the importers' and exporters' chatter: silenced


def test_saved_and_edited_mapping_is_reused(tmp_path, bandai_clip, capsys):
    """`mapping --save` then `retarget --source-mapping`: an edited entry is honoured, a bad one
    is one clear error."""
    import json

    from r2et_blender.cli import main

    clip = bandai_clip("dataset-1_bye_feminine_001.bvh")
    saved = tmp_path / "bandai.json"
    assert main(["mapping", str(clip), "--save", str(saved)]) == 0
    data = json.loads(saved.read_text())
    data["joints"].pop("Neck")  # optional joint removed by the user
    saved.write_text(json.dumps(data))
    target = tmp_path / "target.glb"
    import bpy

    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, mesh = rigs.build_character("mixamo", "T")
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob in (arm, mesh))
    bpy.ops.export_scene.gltf(filepath=str(target), use_selection=True, export_format="GLB")
    out = tmp_path / "out.blend"
    assert main(["retarget", "-s", str(clip), "-t", str(target), "-o", str(out), "--fps", "10",
                 "--source-mapping", str(saved), "-q"]) == 0
    assert out.is_file()
    data["joints"]["Head"] = "NoSuchBone"
    saved.write_text(json.dumps(data))
    assert main(["retarget", "-s", str(clip), "-t", str(target), "-o", str(out), "--fps", "10",
                 "--source-mapping", str(saved), "-q"]) == 1
    assert "NoSuchBone" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# R²ET balance: --weights / --backend / --strength / --balance


LEFT_ARM = ("LeftShoulder", "LeftArm", "LeftForeArm")


@pytest.fixture(scope="module")
def balance_runs(inputs, random_r2et_npz, tmp_path_factory):
    """The short clip onto the character with a random R²ET (numpy backend, ``--weights``), once
    per balance setting; yields {name: output .blend}. The registry is restored afterwards."""
    from r2et_blender.core import methods

    d = tmp_path_factory.mktemp("cli_balance")
    left = d / "left_shape.json"  # the left arm as Shape Only (one entry without "mode": fixed)
    left.write_text(json.dumps({"LeftShoulder": {"mode": "fixed", "weight": 1.0}, "LeftArm": {"weight": 1.0},
                                "LeftForeArm": {"mode": "fixed", "weight": 1.0, "gain": 0.3}}))
    mixed = d / "mixed.json"
    mixed.write_text(json.dumps({"strength": 0.5, "RightArm": {"mode": "learned", "gain": 2.0},
                                 "LeftUpLeg": {"mode": "fixed", "weight": 0.25}}))
    runs = {"learned": ["-m", "r2et"], "wo_gw": ["-m", "r2et_wo_gw"],
            "semantics": ["--balance", "semantics"], "shape": ["--balance", "shape", "--strength", "0.4"],
            "left": ["--balance", left], "mixed": ["--balance", mixed, "--strength", "0.6"]}
    outs = {}
    try:
        for name, extra in runs.items():
            outs[name] = d / f"{name}.blend"
            code = run_cli("retarget", "-s", inputs.short, "-t", inputs.character, "-o", outs[name], "--fps", FPS,
                           "--weights", random_r2et_npz, "-q", *extra)
            assert code == 0, name
        yield outs
    finally:
        methods.set_backend("auto")  # back to the bundled weights (none in the tests)


def _read_result(path: Path) -> SimpleNamespace:
    """The result in a written .blend: its F-curves, its stored balance settings, its cache;
    checks that the keys are what those settings give."""
    import bpy

    from balance_checks import _curves
    from r2et_blender.blender import balance

    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.animation_data
               and o.animation_data.action and balance.METHOD_KEY in o.animation_data.action)
    action = obj.animation_data.action
    stored = obj.bl_system_properties_get()[balance.PROP].to_dict()
    cache = balance.load_cache(action)
    r = SimpleNamespace(obj=obj, curves=_curves(action, obj), stored=stored, cache=cache,
                        method=action[balance.METHOD_KEY])
    _assert_keys_match_settings(r)  # while the file is open
    r.obj = None
    return r


def _bone(data_path: str) -> str:
    return data_path.split('"')[1] if data_path.startswith("pose.bones[") else ""


def _differing(a: SimpleNamespace, b: SimpleNamespace, tol: float = 1e-5) -> set[str]:
    """Bones (or "" for object channels) whose keys differ between two results."""
    assert a.curves.keys() == b.curves.keys()
    out = set()
    for key, (fa, va) in a.curves.items():
        fb, vb = b.curves[key]
        assert np.allclose(fa, fb), key
        if np.abs(va - vb).max() > tol:
            out.add(_bone(key[0]))
    return out


def _limb_bones(r: SimpleNamespace, joints=None) -> set[str]:
    from r2et_blender.blender import balance

    return {r.cache.rig.mapping[j] for j in (joints or balance.BALANCE_JOINTS) if j in r.cache.rig.mapping}


def _assert_keys_match_settings(r: SimpleNamespace) -> None:
    """The keys are what the stored sliders give (re-blended with the core's own semantics:
    learned t = k·gain·w, fixed t = weight, on the full rig): opening the .blend with the add-on
    shows sliders that describe the keys."""
    from balance_checks import _expected_keys
    from r2et_blender.core import blend

    modes = {j: ("learned", "fixed")[s["mode"]] for j, s in r.stored.items() if isinstance(s, dict)}
    weights = {j: s["weight"] if modes[j] == "fixed" else s["gain"] for j, s in r.stored.items() if isinstance(s, dict)}
    assert len(modes) == 10
    rotations = blend.blend_numpy(r.cache.q_sem, r.cache.q_shape, r.cache.w, r.stored["strength"], weights, modes)
    expected = _expected_keys(SimpleNamespace(__name__="r2et_blender"), r.obj, r.cache, rotations)
    assert expected
    for key, values in expected.items():
        assert np.abs(r.curves[key][1] - values).max() < 1e-5, key


def _joint_settings(r: SimpleNamespace, joint: str) -> tuple:
    s = r.stored[joint]
    return ("learned", "fixed")[s["mode"]], pytest.approx(s["gain"]), pytest.approx(s["weight"])


def test_balance_semantics_is_r2et_without_shape_and_gate(balance_runs):
    """Semantics Only (every shape joint fixed at w = 0) gives the keys of w/oGW (strength 0)."""
    from r2et_blender.blender import balance

    sem, wo_gw, learned = (_read_result(balance_runs[k]) for k in ("semantics", "wo_gw", "learned"))
    assert sem.method == "r2et" and wo_gw.method == "r2et_wo_gw"
    assert _differing(sem, wo_gw) == set()
    assert _differing(sem, learned)  # the balance did something
    for j in balance.BALANCE_JOINTS:
        assert _joint_settings(sem, j) == ("fixed", 1.0, 0.0)
    assert sem.stored["strength"] == pytest.approx(sem.cache.strength)  # no --strength: the run's k
    # Without options a run stores its own blend too: w/oGW is learned at k = 0.
    assert wo_gw.stored["strength"] == 0.0 and _joint_settings(wo_gw, "LeftArm") == ("learned", 1.0, 0.5)


def test_balance_shape_differs_from_learned_in_the_limbs_only(balance_runs):
    from r2et_blender.blender import balance

    shape, learned = _read_result(balance_runs["shape"]), _read_result(balance_runs["learned"])
    moved = _differing(shape, learned)
    assert moved and moved <= _limb_bones(shape), moved
    # (only the limbs the do-no-harm checks give a reason move: the arm near the body; the legs
    # keep Copy while the feet are planted)
    for j in balance.BALANCE_JOINTS:
        assert _joint_settings(shape, j) == ("fixed", 1.0, 1.0)
        assert _joint_settings(learned, j) == ("learned", 1.0, 0.5)
    assert shape.stored["strength"] == pytest.approx(0.4)  # stored; no effect on fixed joints
    assert learned.stored["strength"] == pytest.approx(learned.cache.strength)


def test_balance_json_applies(balance_runs):
    """A JSON spec: the left arm as Shape Only equals the shape run there and learned elsewhere;
    gains, fixed weights and a strength (--strength wins over the file's) reach the keys."""
    left, shape, learned = (_read_result(balance_runs[k]) for k in ("left", "shape", "learned"))
    left_arm = _limb_bones(left, LEFT_ARM)
    assert len(left_arm) == 3
    assert _differing(left, shape) & left_arm == set()
    assert _differing(left, learned) == left_arm
    assert [_joint_settings(left, j) for j in LEFT_ARM] == [("fixed", 1.0, 1.0), ("fixed", 1.0, 1.0),
                                                            ("fixed", 0.3, 1.0)]
    assert _joint_settings(left, "RightArm") == ("learned", 1.0, 0.5)

    mixed = _read_result(balance_runs["mixed"])
    assert mixed.stored["strength"] == pytest.approx(0.6)
    assert _joint_settings(mixed, "RightArm") == ("learned", 2.0, 0.5)
    assert _joint_settings(mixed, "LeftUpLeg") == ("fixed", 1.0, 0.25)
    moved = _differing(mixed, learned)
    assert moved and moved <= _limb_bones(mixed)


def test_balance_errors_are_one_line_and_write_nothing(inputs, random_r2et_npz, tmp_path, capsys):
    from r2et_blender.core import methods

    specs = tmp_path / "specs"
    specs.mkdir()

    def spec(name, text):
        (specs / name).write_text(text)
        return specs / name

    out = tmp_path / "out"
    base = ["-s", inputs.short, "-t", inputs.character, "-o", out / "r.blend", "--fps", FPS, "-q"]
    w = ["--weights", random_r2et_npz]
    methods.set_backend("auto")  # the bundled weights, if any
    cases = [] if bundled_weights() else [
        (["--strength", "0.5"], "no R²ET weights yet: using Copy"),  # auto without weights: Copy
    ]
    cases += [
        (["--strength", "1.5", *w], "--strength must be between 0 and 1"),
        (["--strength", "-0.1", *w], "--strength must be between 0 and 1"),
        (["--strength", "abc", *w], "--strength must be a number"),
        (["--balance", specs / "nowhere.json", *w], "no such file"),
        (["--balance", spec("bad.json", "{not json"), *w], "not valid JSON"),
        (["--balance", spec("list.json", "[1, 2]"), *w], "expected a JSON object"),
        (["--balance", spec("head.json", '{"Head": {"mode": "fixed", "weight": 0}}'), *w], "unknown joint 'Head'"),
        (["--balance", spec("mode.json", '{"LeftArm": {"mode": "shape"}}'), *w], "unknown mode"),
        (["--balance", spec("gain.json", '{"LeftArm": {"gain": 3}}'), *w], "LeftArm gain must be between 0 and 2"),
        (["--balance", spec("weight.json", '{"LeftArm": {"weight": "x"}}'), *w], "LeftArm weight must be a number"),
        (["--balance", spec("key.json", '{"LeftArm": {"wieght": 1}}'), *w], "unknown setting(s) wieght"),
        (["--balance", spec("k.json", '{"strength": 2}'), *w], "strength must be between 0 and 1"),
        (["--balance", "semantics", "-m", "copy", *w], "needs R²ET: a Copy run"),
        (["--weights", tmp_path / "missing.npz"], "No R²ET weights file"),
        (["--weights", spec("w.txt", "")], "no R²ET weights file (.pt"),
        (["--backend", "torch", *w], "runs on the numpy backend"),
    ]
    methods.set_backend("auto")
    try:
        for extra, words in cases:
            code = run_cli("retarget", *base, *extra)
            err = capsys.readouterr().err
            assert code == 2, (extra, err)
            _single_error(err, words)
            assert not out.exists(), extra
        # blender -c r2et: the same parser and checks.
        from r2et_blender.blender import cli_command

        assert cli_command.execute(["retarget", *map(str, base), "--balance", "shape", "-m", "copy"]) == 2
        _single_error(capsys.readouterr().err, "needs R²ET")
        assert cli_command.execute(["retarget", "--help"]) == 0
        help_text = capsys.readouterr().out
        assert "--balance" in help_text and "--strength" in help_text and "--weights" in help_text
    finally:
        methods.set_backend("auto")
