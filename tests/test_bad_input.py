"""Bad and unusual input through the command line (issue #17): nothing of the user's is lost,
and every refusal is one line.

Each refusal is checked the same way (:func:`refused`): a non-zero exit code, exactly one line
on stderr (``error: FILE: message``, naming the file at fault), no traceback, no output written,
and every input file byte for byte as it was (SHA-256). Runs are in-process
(``r2et_blender.cli.main``) with ``--fps 10`` and ``-m copy`` to stay fast; the pipe and the
chatter of Blender's importers need a real process.
"""
from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from test_file_formats import CLIP, FPS, error_lines, run_cli, save_character, stderr_lines, write_scene

from r2et_blender.paths import REPO_ROOT


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _bvh_parts(text: str) -> tuple[str, list[str], str]:
    """(hierarchy up to MOTION, frame lines, the Frame Time line) of a BVH text."""
    head, motion = text.split("MOTION", 1)
    lines = [ln for ln in motion.strip().splitlines() if ln.strip()]
    return head, lines[2:], lines[1]


def _bvh(head: str, frames: list[str], frame_time: str, header_frames: int | None = None) -> str:
    n = len(frames) if header_frames is None else header_frames
    return head + f"MOTION\nFrames: {n}\n{frame_time}\n" + "\n".join(frames) + "\n"


@pytest.fixture(scope="module")
def files(bandai_clip, tmp_path_factory) -> SimpleNamespace:
    """A short real clip, a character, and bad files made from them."""
    d = tmp_path_factory.mktemp("bad_input")
    head, frames, ft = _bvh_parts(bandai_clip(CLIP).read_text())
    ns = SimpleNamespace(dir=d, head=head, frames=frames, frame_time=ft)
    ns.short = d / "short.bvh"
    ns.short.write_text(_bvh(head, frames[:30], ft))
    ns.character = save_character(d / "hero.glb", convention="mixamo", rest="T")
    return ns


def _inputs(files) -> dict:
    return {p: sha(p) for p in files.dir.iterdir() if p.is_file()}


def refused(files, capsys, args, name: str, words: str = "", code: int | None = None) -> str:
    """Run ``retarget ARGS``: refused with one line naming ``name``; inputs unchanged."""
    before = _inputs(files)
    outdir = Path(tempfile.mkdtemp(prefix="out_", dir=files.dir.parent))
    args = [str(a).replace("@OUT", str(outdir)) for a in args]
    got = run_cli("retarget", *args)
    err = capsys.readouterr().err
    lines = stderr_lines(err)
    assert got != 0, err
    if code is not None:
        assert got == code, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert name in lines[0], lines[0]
    assert words in lines[0], lines[0]
    assert _inputs(files) == before, "an input file changed"
    assert not any(outdir.iterdir()), list(outdir.iterdir())
    return lines[0]


def _write(files, name: str, data) -> Path:
    path = files.dir / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data)
    return path


# ----------------------------------------------------------------------------------------------
# data loss: no output may be an input


def test_out_equal_to_the_source_or_target_is_refused(files, capsys, tmp_path):
    s, t = files.short, files.character
    base = ["--fps", FPS, "-m", "copy"]
    refused(files, capsys, ["-s", s, "-t", t, "-o", s, *base], "short.bvh", "the input file", code=2)
    refused(files, capsys, ["-s", s, "-t", t, "-o", t, *base], "hero.glb", "the input file", code=2)
    # the same file by another way: a symlink, a '..' detour, a hard link, another letter case
    link = tmp_path / "link.bvh"
    link.symlink_to(s)
    refused(files, capsys, ["-s", s, "-t", t, "-o", link, *base], "short.bvh", "the input file", code=2)
    detour = files.dir / ".." / files.dir.name / "hero.glb"
    refused(files, capsys, ["-s", s, "-t", t, "-o", detour, *base], "hero.glb", "the input file", code=2)
    hard = tmp_path / "hard.glb"
    os.link(t, hard)
    refused(files, capsys, ["-s", s, "-t", hard, "-o", t, *base], "hero.glb", "the input file", code=2)
    upper = files.dir / "SHORT.BVH"
    refused(files, capsys, ["-s", s, "-t", t, "-o", upper, *base], "short.bvh", "the input file", code=2)


def test_batch_template_onto_a_source_is_refused(files, capsys):
    other = _write(files, "other.bvh", files.short.read_text())
    try:
        # "{source}.bvh" in the sources' folder is each source itself
        refused(files, capsys, ["-s", files.short, other, "-t", files.character,
                                "-o", files.dir / "{source}.bvh", "--fps", FPS], "short.bvh", "the input file", code=2)
        # a folder output whose file name is the other source's
        refused(files, capsys, ["-s", files.short, other, "-t", files.character, "-o", files.dir / "{source}",
                                "--format", "bvh", "--fps", FPS], "the input file", code=2)
    finally:
        other.unlink()


def test_mapping_save_onto_the_rig_file_is_refused(files, capsys):
    before = sha(files.character)
    assert run_cli("mapping", files.character, "--save", files.character) == 1
    line = stderr_lines(capsys.readouterr().err)
    assert len(line) == 1 and "the input file" in line[0]
    assert sha(files.character) == before


# ----------------------------------------------------------------------------------------------
# one clear line


def test_truncated_and_empty_bvh(files, capsys):
    text = files.short.read_text()
    cut = _write(files, "cut.bvh", text[:-40])
    last = len(re.split(r"\r\n|\r|\n", text[:-40]))
    refused(files, capsys, ["-s", cut, "-t", files.character, "-o", "@OUT/r.blend"], "cut.bvh",
            f"not a BVH file (truncated in MOTION at line {last})")
    half = _write(files, "half.bvh", text[:400])
    refused(files, capsys, ["-s", half, "-t", files.character, "-o", "@OUT/r.blend"], "half.bvh",
            "not a BVH file (truncated in HIERARCHY at line")
    empty = _write(files, "empty.bvh", "")
    refused(files, capsys, ["-s", empty, "-t", files.character, "-o", "@OUT/r.blend"], "empty.bvh",
            "not a BVH file (the file is empty)")
    # a bad target is checked the same way, before the work
    refused(files, capsys, ["-s", files.short, "-t", cut, "-o", "@OUT/r.blend"], "cut.bvh", "truncated in MOTION")
    for p in (cut, half, empty):
        p.unlink()


@pytest.mark.parametrize("suffix, words", [(".bvh", "not a BVH file"), (".fbx", "not an FBX file"),
                                           (".glb", "not a glTF binary file"), (".blend", "not a .blend file"),
                                           (".gltf", "not a glTF file")])
def test_random_bytes(files, capsys, suffix, words):
    import random

    noise = _write(files, "noise" + suffix, random.Random(suffix).randbytes(5000))
    try:
        refused(files, capsys, ["-s", noise, "-t", files.character, "-o", "@OUT/r.blend"], noise.name, words)
        refused(files, capsys, ["-s", files.short, "-t", noise, "-o", "@OUT/r.blend"], noise.name, words)
    finally:
        noise.unlink()


def test_non_finite_channel_is_named(files, capsys):
    frames = list(files.frames[:20])
    values = frames[6].split()
    values[4] = "nan"  # the root joint's 5th channel
    frames[6] = " ".join(values)
    nan = _write(files, "nan.bvh", _bvh(files.head, frames, files.frame_time))
    frames[6] = frames[7].replace(frames[7].split()[0], "inf", 1)
    inf = _write(files, "inf.bvh", _bvh(files.head, frames, files.frame_time))
    try:
        refused(files, capsys, ["-s", nan, "-t", files.character, "-o", "@OUT/r.blend"], "nan.bvh",
                "joint_Root Xrotation is nan at frame 7 (line ")
        refused(files, capsys, ["-s", inf, "-t", files.character, "-o", "@OUT/r.blend"], "inf.bvh",
                "joint_Root Xposition is inf at frame 7")
    finally:
        nan.unlink()
        inf.unlink()


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder no file can be created in: chmod 555, or for root (whom permissions do not stop)
    a sysfs folder; skips where neither refuses a new file."""
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, Path("/sys/kernel")):
        try:
            fd, probe = tempfile.mkstemp(dir=candidate)
        except OSError:
            return candidate
        os.close(fd)
        os.remove(probe)
    pytest.skip("no read-only folder here")


def test_read_only_output_folder_is_named_before_the_work(files, capsys, tmp_path):
    folder = _read_only_folder(tmp_path)
    out = folder / "r2et_result.blend"
    t0 = time.perf_counter()
    line = refused(files, capsys, ["-s", files.short, "-t", files.character, "-o", out, "--fps", FPS],
                   str(out), "not writable")
    assert "short.bvh" not in line
    assert time.perf_counter() - t0 < 2.0  # refused before any import
    assert not out.exists()


def test_output_below_a_file_is_refused(files, capsys):
    out = files.short / "sub" / "r.blend"
    refused(files, capsys, ["-s", files.short, "-t", files.character, "-o", out], "r.blend", "is a file")


def test_mesh_without_weights_names_the_target(files, capsys):
    import bpy

    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, mesh = rigs.build_character("mixamo", "T", name="Bare", resolution=0.5)
    mesh.vertex_groups.clear()
    bare = files.dir / "bare.blend"
    write_scene(bare, [arm, mesh])
    try:
        line = refused(files, capsys, ["-s", files.short, "-t", bare, "-o", "@OUT/r.blend", "--fps", FPS],
                       "bare.blend", "no skin weights")
        assert line.startswith("error: bare.blend:") and "short.bvh" not in line
    finally:
        bare.unlink()


@pytest.mark.parametrize("fps", ["-5", "nan", "0", "inf", "abc", "1e9"])
def test_bad_fps_is_a_usage_error(files, capsys, fps):
    refused(files, capsys, ["-s", files.short, "-t", files.character, "-o", "@OUT/r.blend", "--fps", fps],
            "--fps", "--fps must be", code=2)


def test_folder_as_source(files, capsys, tmp_path):
    folder = tmp_path / "clips.bvh"
    folder.mkdir()
    refused(files, capsys, ["-s", folder, "-t", files.character, "-o", "@OUT/r.blend"], "clips.bvh",
            "is a folder, not a")


def test_frame_count_over_the_limit_is_refused_from_the_header(files, capsys):
    from r2et_blender.core.bvh_check import MAX_FRAMES

    long = _write(files, "long.bvh", _bvh(files.head, files.frames[:3], files.frame_time, MAX_FRAMES + 1))
    try:
        t0 = time.perf_counter()
        refused(files, capsys, ["-s", long, "-t", files.character, "-o", "@OUT/r.blend"], "long.bvh",
                f"{MAX_FRAMES + 1} frames")
        assert time.perf_counter() - t0 < 1.5
    finally:
        long.unlink()


def test_frame_time_zero_and_no_frames(files, capsys):
    zero = _write(files, "zero_dt.bvh", _bvh(files.head, files.frames[:10], "Frame Time: 0"))
    none = _write(files, "no_frames.bvh", _bvh(files.head, [], files.frame_time))
    try:
        refused(files, capsys, ["-s", zero, "-t", files.character, "-o", "@OUT/r.blend"], "zero_dt.bvh",
                "Frame Time 0 at line")
        refused(files, capsys, ["-s", none, "-t", files.character, "-o", "@OUT/r.blend"], "no_frames.bvh",
                "no frames of motion")
    finally:
        zero.unlink()
        none.unlink()


def test_frames_header_disagreeing_with_the_data_is_reported(files, capsys, tmp_path):
    odd = _write(files, "odd.bvh", _bvh(files.head, files.frames[:20], files.frame_time, header_frames=25))
    try:
        out = tmp_path / "odd.blend"
        assert run_cli("retarget", "-s", odd, "-t", files.character, "-o", out, "-m", "copy") == 0
        lines = stderr_lines(capsys.readouterr().err)
        assert len(lines) == 1 and "the Frames header says 25 frames, the data has 20" in lines[0], lines
        assert "20 frames of 'odd'" in lines[0]
        assert out.is_file()
    finally:
        odd.unlink()


def test_two_armatures_are_picked_by_a_stated_rule(files, capsys, tmp_path):
    import bpy

    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    small, _ = rigs.build_character("mixamo", "T", name="Small", resolution=0.5, fingers=False)
    big, _ = rigs.build_character("ue", "T", name="Big", resolution=0.5, location=(2, 0, 0))
    pair = tmp_path / "pair.blend"
    write_scene(pair, list(bpy.context.scene.objects))
    out = tmp_path / "r.blend"
    assert run_cli("retarget", "-s", files.short, "-t", pair, "-o", out, "-m", "copy", "--fps", FPS) == 0
    lines = stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "2 armatures (Big, Small): took 'Big' as target" in lines[0], lines
    assert "--target-armature NAME chooses" in lines[0]
    assert run_cli("retarget", "-s", files.short, "-t", pair, "-o", out, "-m", "copy", "--fps", FPS,
                   "--target-armature", "Small", "-q") == 0
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False)
    assert bpy.data.objects["Small"].animation_data.action is not None
    refused(files, capsys, ["-s", files.short, "-t", pair, "-o", "@OUT/r.blend", "--target-armature", "Nope"],
            "pair.blend", "no armature named 'Nope' (armatures: Big, Small)")


def test_batch_ends_with_one_summary_line(files, capsys, tmp_path):
    bad = _write(files, "bad.bvh", "HIERARCHY\nROOT Hips\n{\n")
    try:
        code = run_cli("retarget", "-s", files.short, bad, files.short.with_name("missing.bvh"), "-t",
                       files.character, "-o", tmp_path, "-m", "copy", "--fps", FPS)
        lines = stderr_lines(capsys.readouterr().err)
        assert code == 1
        assert lines[-1] == "1 of 3 written, 2 failed: bad.bvh, missing.bvh", lines
        assert len(error_lines("\n".join(lines))) == 2
    finally:
        bad.unlink()


# ----------------------------------------------------------------------------------------------
# a real process: the pipe, the chatter


def _env(tmp_path: Path) -> dict:
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender_user")
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def test_methods_into_a_closed_pipe(tmp_path):
    """``r2et methods | head -1``: the reader leaves early; no BrokenPipe traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "r2et_blender", "methods"], cwd=tmp_path, env=_env(tmp_path),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # closed before the first line is written
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert err.strip() == "", err


def test_importer_chatter_only_with_verbose(files, tmp_path):
    def run(*extra):
        return subprocess.run([sys.executable, "-m", "r2et_blender", "retarget", "-s", str(files.short), "-t",
                               str(files.character), "-o", str(tmp_path / "r.fbx"), "-m", "copy", "--fps", str(FPS),
                               *extra], cwd=tmp_path, env=_env(tmp_path), capture_output=True, text=True, timeout=180)

    quiet, verbose = run(), run("--verbose")
    assert quiet.returncode == 0 and verbose.returncode == 0, quiet.stderr + verbose.stderr
    assert quiet.stdout.strip() == "", quiet.stdout
    assert len(verbose.stdout.strip().splitlines()) >= 3, verbose.stdout  # the importers' own lines
    for proc in (quiet, verbose):
        lines = stderr_lines(proc.stderr)
        assert len(lines) == 1 and lines[0].startswith("short.bvh: copy:"), proc.stderr
