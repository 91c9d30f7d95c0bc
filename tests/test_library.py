"""``r2et library``: a motion library (clips × characters) retargeted on a dask LocalCluster of
worker processes. Short clips (a real clip cut to a few frames, sampled at 10 fps) keep it cheap.
"""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_file_formats import CLIP, FPS, error_lines, run_cli, save_character, stderr_lines

pytest.importorskip("distributed")


def _cut(text: str, start: int, count: int) -> str:
    """The BVH ``text`` cut to ``count`` frames from ``start`` (the header says how many)."""
    head, motion = text.split("MOTION", 1)
    lines = motion.strip().splitlines()
    frames = [ln for ln in lines[2:] if ln.strip()][start:start + count]
    return head + f"MOTION\nFrames: {count}\n" + lines[1] + "\n" + "\n".join(frames) + "\n"


@pytest.fixture(scope="module")
def library(bandai_clip, tmp_path_factory):
    d = tmp_path_factory.mktemp("library")
    text = bandai_clip(CLIP).read_text()
    clips = d / "clips"
    clips.mkdir()
    for i, name in enumerate(("wave", "bye", "turn")):
        (clips / f"{name}.bvh").write_text(_cut(text, 40 * i, 12))
    chars = [save_character(d / "hero.glb", convention="mixamo", rest="T"),
             save_character(d / "tall.glb", convention="ue", rest="A", height=1.9)]
    return d, text, clips, chars


def _rows(out: Path) -> dict[tuple[str, str], dict]:
    with open(out / "results.csv", newline="") as fh:
        return {(r["clip"], r["character"]): r for r in csv.DictReader(fh)}


def _library(capsys, *args):
    code = run_cli("library", *args, "--method", "copy", "--fps", FPS, "--format", "bvh")
    return code, capsys.readouterr().err


def test_library_on_a_local_cluster(library, tmp_path, capsys):
    d, text, shared_clips, chars = library
    clips = tmp_path / "clips"
    shutil.copytree(shared_clips, clips)
    bad = tmp_path / "in" / "broken.bvh"
    bad.parent.mkdir()
    bad.write_text("this is not a motion file\n")
    out = clips / "out"  # inside a folder it reads: outputs are never taken for clips
    # 1. Three clips and an injected bad one × two characters on two worker processes.
    code, err = _library(capsys, "--motions", clips, bad, "--characters", *chars, "--out", out, "--workers", "2")
    assert code == 1, err
    rows = _rows(out)
    assert len(rows) == 8
    failed = {k for k, r in rows.items() if r["status"] == "failed"}
    assert failed == {("broken.bvh", "hero.glb"), ("broken.bvh", "tall.glb")}
    assert all("not a BVH file" in rows[k]["error"] for k in failed)
    errors = error_lines(err)
    assert len(errors) == 2 and all(e.startswith("error: broken.bvh × ") for e in errors), err
    assert "Traceback" not in err
    good = {k: r for k, r in rows.items() if k not in failed}
    assert all(r["status"] == "done" and r["method"] == "copy" and int(r["frames"]) > 0 for r in good.values())
    assert all(float(r["penetration_copy"]) >= 0 for r in good.values())  # the readout is in the table
    outputs = sorted(p.name for p in out.glob("*.bvh"))
    assert len(outputs) == 6 and len(list(out.glob("*.bvh.json"))) == 6
    assert "| wave.bvh | hero.glb | done | copy |" in (out / "results.md").read_text()
    assert "6 of 8 done, 2 failed: broken.bvh × hero.glb, broken.bvh × tall.glb" in stderr_lines(err)[-1]

    # An output equals what `retarget` writes for the same files in one process.
    single = tmp_path / "single.bvh"
    assert run_cli("retarget", "-s", clips / "bye.bvh", "-t", chars[0], "-o", single, "-m", "copy",
                   "--fps", FPS, "-q") == 0
    capsys.readouterr()
    assert (out / good[("bye.bvh", "hero.glb")]["output"]).read_text() == single.read_text()

    # 2. A rerun skips every completed task (no cluster is started for them).
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.bvh")}
    code, err = _library(capsys, "--motions", clips, "--characters", *chars, "--out", out)
    assert code == 0, err
    assert {r["status"] for r in _rows(out).values()} == {"skipped"}
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.bvh")} == stamps
    # ... and so does a manifest naming the same pairs (paths relative to it).
    manifest = tmp_path / "pairs.csv"
    manifest.write_text("clip,character\n" + "".join(f"clips/{c}.bvh,{h}\n" for c in ("wave", "turn")
                                                      for h in chars))
    code, err = _library(capsys, "--manifest", manifest, "--out", out)
    assert code == 0, err
    assert [r["status"] for r in _rows(out).values()] == ["skipped"] * 4

    # 3. A changed clip is redone (onto both characters), its old outputs replaced; the rest skipped.
    # This time on a running scheduler, as on a real cluster.
    (clips / "bye.bvh").write_text(_cut(text, 200, 12))
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        code, err = _library(capsys, "--motions", clips, "--characters", *chars, "--out", out,
                             "--scheduler", cluster.scheduler_address)
    assert code == 0, err
    rows = _rows(out)
    assert {k for k, r in rows.items() if r["status"] == "done"} == {("bye.bvh", "hero.glb"), ("bye.bvh", "tall.glb")}
    assert sum(r["status"] == "skipped" for r in rows.values()) == 4
    now = sorted(p.name for p in out.glob("*.bvh"))
    assert len(now) == 6 and len(list(out.glob("*.bvh.json"))) == 6
    assert {n for n in outputs if n.startswith("bye__")}.isdisjoint(now)
    assert {n for n in outputs if not n.startswith("bye__")} <= set(now)


def test_bad_options_are_one_line(library, tmp_path, capsys):
    d, _, clips, chars = library
    code, err = _library(capsys, "--motions", tmp_path / "nowhere", "--characters", *chars, "--out", tmp_path)
    assert code == 2
    lines = stderr_lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: --motions") and "nowhere" in lines[0], err
    code = run_cli("library", "--motions", clips, "--characters", *chars, "--out", tmp_path, "-m", "copy",
                   "--balance", "shape")
    assert code == 2 and "need R²ET" in capsys.readouterr().err


def test_missing_dask_names_the_extra(library, tmp_path, capsys, monkeypatch):
    _, _, clips, chars = library
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    code = run_cli("library", "--motions", clips, "--characters", *chars, "--out", tmp_path / "o")
    lines = stderr_lines(capsys.readouterr().err)
    assert code == 2 and len(lines) == 1, lines
    assert "distributed" in lines[0] and 'pip install "r2et-blender[cluster]"' in lines[0]
    assert not (tmp_path / "o").exists()


def test_the_add_on_path_never_imports_dask():
    code = ("import sys, r2et_blender, r2et_blender.cli, r2et_blender.core.methods; "
            "sys.exit(any(m.split('.')[0] in ('dask', 'distributed') for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_plan_keeps_a_character_on_few_workers_and_balances_them():
    """Tasks go to workers by character in equal shares, interleaved for the submit window."""
    from types import SimpleNamespace

    from r2et_blender.library.cluster import plan

    tasks = [SimpleNamespace(clip=f"c{i}", character_hash=ch) for i in range(6) for ch in ("A", "B")]
    planned = plan(tasks, ["w0", "w1"])
    assert sorted(id(t) for t, _ in planned) == sorted(id(t) for t in tasks)  # every task once
    by_worker = {w: [t.character_hash for t, h in planned if h == w] for w in ("w0", "w1")}
    assert by_worker == {"w0": ["A"] * 6, "w1": ["B"] * 6}
    assert [h for h, _ in zip([h for _, h in planned], range(4))] == ["w0", "w1", "w0", "w1"]
    # three characters on two workers: 9 tasks each, the middle character split between them
    tasks3 = [SimpleNamespace(clip=f"c{i}", character_hash=ch) for i in range(6) for ch in "ABC"]
    shares = [[t.character_hash for t, h in plan(tasks3, ["w0", "w1"]) if h == w] for w in ("w0", "w1")]
    assert [len(s) for s in shares] == [9, 9] and set(shares[0]) == {"A", "B"} and set(shares[1]) == {"B", "C"}
    # one worker (or none): grouped by character, no preference
    assert [(t.character_hash, h) for t, h in plan(tasks, ["w0"])] == [("A", None)] * 6 + [("B", None)] * 6
