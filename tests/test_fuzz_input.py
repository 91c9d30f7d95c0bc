"""A seeded fuzz test of the input checks (issue #17): at least 1,000 generated cases end with
zero tracebacks and zero modified inputs.

The cases exercise the cheap layers every run goes through before any work, in-process:

- BVH files (:func:`r2et_blender.core.bvh_check.check_bvh`, and the signature check for the
  other suffixes): random rigs (1 to 40 joints, random trees, names with spaces, digits, unicode,
  humanoid names), offsets at three scales (cm, m, mm), channel orders, 0 to 300 frames at
  random rates, then mutations: NaN / inf injection, truncation at a random byte, a wrong or
  missing Frame Time, a Frames header that disagrees with the data, an over-long header, a
  corrupted token, a deleted line, CR or CRLF line ends, random bytes, a wrong extension. A case
  passes when the check either accepts the file or raises one :class:`R2ETError` line naming
  it; a file it accepts must import with Blender's own BVH importer (checked on a sample), and
  an unmutated file must be accepted with its frame and channel counts.
- Bone mapping on random synthetic rigs (:func:`detect_mapping`): a mapping that validates, or
  one MappingError line.
- Output paths (:func:`refuse_collisions`) against inputs reached through symlinks, hard links,
  ``..`` and other letter cases: refused exactly when an output is an input, and then also by
  the command line (exit 2, one line, no file touched).
- ``--fps`` values (:func:`check_fps`): accepted exactly when finite and in (0, 1000].

A few cases run the whole command line end to end on generated humanoid BVH files.
"""
from __future__ import annotations

import hashlib
import io
import math
import os
import random
import time
from contextlib import redirect_stderr
from pathlib import Path

import numpy as np
import pytest

from r2et_blender.core import bvh_check, input_checks
from r2et_blender.core.errors import MappingError, R2ETError
from r2et_blender.core.mapping import detect_mapping, validate_mapping

SEED = 17
HUMANOID = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftUpLeg", "LeftLeg", "LeftFoot",
            "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "LeftShoulder", "LeftArm",
            "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
HUMANOID_PARENT = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 0, 10, 11, 12, 3, 14, 15, 16, 3, 18, 19, 20]
WORDS = ["bone", "Joint", "arm", "leg", "Chest", "hand_L", "pelvis", "Bip01 L Thigh", "mixamorig:Hips",
         "DEF-spine.003", "Bön_ø", "頭", "x", "thigh.R", "ORG-hand.L", "twist", "End", "ROOT", "12"]
CHANNELS_POS = ["Xposition", "Yposition", "Zposition"]
CHANNELS_ROT = ["Xrotation", "Yrotation", "Zrotation"]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------------
# generated BVH files


def random_skeleton(rng: random.Random) -> dict:
    if rng.random() < 0.3:
        names, parents = list(HUMANOID), list(HUMANOID_PARENT)
    else:
        n = rng.randint(1, 40)
        names = [f"{rng.choice(WORDS)}{i}" if rng.random() < 0.8 else rng.choice(WORDS) for i in range(n)]
        parents = [-1] + [rng.randrange(i) for i in range(1, n)]
    scale = rng.choice([100.0, 1.0, 0.001])
    offsets = [[rng.gauss(0, 0.3) * scale for _ in range(3)] for _ in names]
    channels = []
    for i in range(len(names)):
        rot = rng.sample(CHANNELS_ROT, 3)
        if parents[i] < 0 or rng.random() < 0.1:
            channels.append(rng.sample(CHANNELS_POS, 3) + rot if rng.random() < 0.8 else rot + CHANNELS_POS)
        else:
            channels.append(rot if rng.random() < 0.95 else [])
    return {"names": names, "parents": parents, "offsets": offsets, "channels": channels}


def bvh_text(skel: dict, frames: int, dt: float, rng: random.Random, header_frames: int | None = None) -> str:
    names, parents = skel["names"], skel["parents"]
    kids = {i: [c for c, p in enumerate(parents) if p == i] for i in range(len(names))}
    out = ["HIERARCHY"]

    def joint(i: int, depth: int) -> None:
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if parents[i] < 0 else 'JOINT'} {names[i]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in skel['offsets'][i])}")
        ch = skel["channels"][i]
        out.append(f"{pad}  CHANNELS {len(ch)}{''.join(' ' + c for c in ch)}")
        for c in kids[i]:
            joint(c, depth + 1)
        if not kids[i]:
            out.append(f"{pad}  End Site")
            out.append(f"{pad}  {{")
            out.append(f"{pad}    OFFSET 0.0 {rng.uniform(0.01, 10):.4f} 0.0")
            out.append(f"{pad}  }}")
        out.append(f"{pad}}}")

    for root in (i for i, p in enumerate(parents) if p < 0):
        joint(root, 0)
    width = sum(len(c) for c in skel["channels"])
    out += ["MOTION", f"Frames: {frames if header_frames is None else header_frames}", f"Frame Time: {dt:.7f}"]
    for _ in range(frames):
        out.append(" ".join(f"{rng.gauss(0, 30):.4f}" for _ in range(width)))
    return "\n".join(out) + "\n"


MUTATIONS = ("none", "nan", "inf", "truncate", "frame_time", "frames_header", "long_header", "token",
             "delete_line", "crlf", "cr", "bytes", "extension", "empty", "whitespace")


def mutate(text: str, kind: str, rng: random.Random) -> tuple[bytes, str]:
    """(file content, suffix) of a mutation of a BVH text."""
    lines = text.split("\n")
    motion = next(i for i, ln in enumerate(lines) if ln == "MOTION")
    data = list(range(motion + 3, len(lines) - 1))
    if kind in ("nan", "inf") and data:
        k = rng.choice(data)
        words = lines[k].split()
        if words:
            words[rng.randrange(len(words))] = rng.choice(["nan", "NaN", "inf", "-inf"]) if kind == "nan" else "inf"
            lines[k] = " ".join(words)
    elif kind == "truncate":
        return text.encode()[:rng.randrange(len(text.encode()))], ".bvh"
    elif kind == "frame_time":
        lines[motion + 2] = "Frame Time: " + rng.choice(["0", "-0.03", "nan", "inf", "abc", "1e-9", "", "0.0 0.1"])
    elif kind == "frames_header":
        lines[motion + 1] = "Frames: " + rng.choice([str(rng.randint(0, 500)), "-3", "4.5", "x", ""])
    elif kind == "long_header":
        lines[motion + 1] = f"Frames: {bvh_check.MAX_FRAMES + rng.randint(1, 10**7)}"
    elif kind == "token":
        k = rng.randrange(len(lines))
        words = lines[k].split()
        if words:
            words[rng.randrange(len(words))] = rng.choice(["x1", "{", "}", "OFFSET", "JOINT", "1,5", "--", "ROOT"])
            lines[k] = " ".join(words)
    elif kind == "delete_line":
        del lines[rng.randrange(len(lines) - 1)]
    elif kind == "crlf":
        return "\r\n".join(lines).encode(), ".bvh"
    elif kind == "cr":
        return "\r".join(lines).encode(), ".bvh"
    elif kind == "bytes":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 3000))), rng.choice([".bvh", ".fbx", ".glb"])
    elif kind == "extension":
        return text.encode(), rng.choice([".fbx", ".glb", ".gltf", ".blend"])
    elif kind == "empty":
        return b"", rng.choice([".bvh", ".fbx", ".glb", ".gltf", ".blend"])
    elif kind == "whitespace":
        return b" \n\t\n  \r\n", ".bvh"
    return "\n".join(lines).encode(), ".bvh"


def check_file(path: Path):
    """The check a run makes before importing ``path``: the BVH check or the signature check."""
    if path.suffix == ".bvh":
        return bvh_check.check_bvh(path)
    input_checks.check_signature(path)
    return None


def test_fuzz_bvh_and_signatures(tmp_path):
    rng = random.Random(SEED)
    t0 = time.perf_counter()
    tracebacks, changed, accepted, refused = [], [], [], 0
    n_cases = 700
    for case in range(n_cases):
        skel = random_skeleton(rng)
        frames = rng.choice([0, 1, 2, rng.randint(3, 40), rng.randint(40, 300)])
        dt = 1.0 / rng.choice([24, 25, 30, 60, 120, 7.5])
        text = bvh_text(skel, frames, dt, rng)
        kind = rng.choice(MUTATIONS) if rng.random() < 0.8 else "none"
        content, suffix = mutate(text, kind, rng)
        path = tmp_path / f"case{case:04d}{suffix}"
        path.write_bytes(content)
        before = sha(path)
        try:
            info = check_file(path)
        except R2ETError as exc:
            refused += 1
            msg = str(exc)
            assert "\n" not in msg and msg.startswith(path.name + ":"), (kind, msg)
            if kind == "none":
                assert frames == 0 and "no frames" in msg, msg  # only an empty motion is refused
        except Exception as exc:  # noqa: BLE001  (a traceback: what this test hunts)
            tracebacks.append((case, kind, f"{type(exc).__name__}: {exc}"))
        else:
            if kind == "none":
                assert info.frames == frames and len(info.channels) == sum(len(c) for c in skel["channels"])
                assert info.notes == []
            if info is not None:
                accepted.append(path)
        if sha(path) != before:
            changed.append(path.name)
    assert tracebacks == [], tracebacks[:5]
    assert changed == []
    assert refused > n_cases // 3 and len(accepted) > n_cases // 10, (refused, len(accepted))
    # Soundness on a sample: what the check accepts, Blender's BVH importer reads.
    import bpy

    from r2et_blender.blender import file_io

    for path in rng.sample(accepted, min(60, len(accepted))):
        bpy.ops.wm.read_homefile(use_empty=True)
        before = sha(path)
        with file_io.quiet_output():
            result = bpy.ops.import_anim.bvh(filepath=str(path))
        assert result == {"FINISHED"}, path.name
        assert sha(path) == before
    assert time.perf_counter() - t0 < 150


# ----------------------------------------------------------------------------------------------
# bone mapping on random rigs


def test_fuzz_mapping_on_random_rigs():
    rng = random.Random(SEED + 1)
    tracebacks, mapped = [], 0
    for case in range(250):
        if rng.random() < 0.5:  # a humanoid with some bones renamed, dropped or shuffled
            style = rng.choice([lambda n: n, str.lower, lambda n: f"mixamorig:{n}",
                                lambda n: n.replace("Left", "L_").replace("Right", "R_")])
            names = [style(n) if rng.random() > 0.05 else rng.choice(WORDS) + str(case) for n in HUMANOID]
            parents = list(HUMANOID_PARENT)
        else:
            n = rng.randint(0, 30)
            names = [rng.choice(WORDS) + ("" if rng.random() < 0.3 else str(i)) for i in range(n)]
            parents = [-1] + [rng.randrange(i) for i in range(1, n)] if n else []
        bones = [(b, names[p] if p >= 0 else None) for b, p in zip(names, parents)]
        rng.shuffle(bones)
        try:
            m = detect_mapping(bones)
        except MappingError as exc:
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001
            tracebacks.append((case, f"{type(exc).__name__}: {exc}"))
        else:
            validate_mapping(m, bones)
            mapped += 1
    assert tracebacks == [], tracebacks[:5]
    assert mapped > 20


# ----------------------------------------------------------------------------------------------
# colliding paths


def _variants(path: Path, tmp: Path, rng: random.Random) -> list[tuple[Path, bool]]:
    """Ways to name ``path`` (True: it is that file) or a file beside it (False)."""
    link = tmp / f"link{rng.randrange(10**9)}{path.suffix}"
    link.symlink_to(path)
    hard = tmp / f"hard{rng.randrange(10**9)}{path.suffix}"
    os.link(path, hard)
    return [(path, True), (link, True), (hard, True), (path.parent / ".." / path.parent.name / path.name, True),
            (path.with_name(path.name.upper()), True), (path.with_name("new_" + path.name), False),
            (tmp / "sub" / path.name, False), (path.with_suffix(".blend"), False)]


def test_fuzz_colliding_paths(tmp_path, capsys):
    from r2et_blender import cli

    rng = random.Random(SEED + 2)
    folder = tmp_path / "inputs"
    folder.mkdir()
    inputs = []
    for name in ("walk.bvh", "hero.glb", "Run Fast.fbx", "map.json"):
        p = folder / name
        p.write_bytes(os.urandom(64))
        inputs.append(p)
    sums = {p: sha(p) for p in inputs}
    tracebacks, cli_runs = [], 0
    for case in range(200):
        sources = rng.sample(inputs[:3], rng.randint(1, 2))
        target = rng.choice([p for p in inputs[:3]])
        chosen, expect = [], False
        run_inputs = {*sources, target, inputs[3]}
        for src in sources:
            victim = rng.choice(inputs)
            out, same = rng.choice(_variants(victim, tmp_path, rng))
            chosen.append(out)
            expect |= same and victim in run_inputs
        if len({input_checks._key(o) for o in chosen}) < len(chosen):
            expect = True  # two outputs are one file
        try:
            input_checks.refuse_collisions(chosen, [*sources, target, inputs[3]])
            got = False
        except input_checks.UsageError as exc:
            got = True
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001
            tracebacks.append((case, f"{type(exc).__name__}: {exc}"))
            continue
        assert got == expect, (case, chosen, sources)
        if expect and len(sources) == 1 and case % 4 == 0:  # the command line refuses it too
            err = io.StringIO()
            with redirect_stderr(err):
                code = cli.main(["retarget", "-s", str(sources[0]), "-t", str(target), "-o", str(chosen[0]),
                                 "--source-mapping", str(inputs[3]), "-m", "copy"])
            lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
            assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err.getvalue()
            cli_runs += 1
        assert {p: sha(p) for p in inputs} == sums, case
    assert tracebacks == [], tracebacks[:5]
    assert cli_runs >= 5


def test_fuzz_fps_values():
    rng = random.Random(SEED + 3)
    for _ in range(200):
        raw = rng.choice([str(rng.uniform(-100, 2000)), "nan", "inf", "-inf", "0", "", "abc", "1e400",
                          str(rng.randint(-5, 300)), "0x10", " 30 ", "30fps"])
        try:
            fps = input_checks.check_fps(raw)
        except input_checks.UsageError as exc:
            assert "--fps" in str(exc) and "\n" not in str(exc)
            try:
                value = float(raw)
            except ValueError:
                continue
            assert not (math.isfinite(value) and 0 < value <= input_checks.MAX_FPS), raw
        else:
            assert math.isfinite(fps) and 0 < fps <= input_checks.MAX_FPS, raw


# ----------------------------------------------------------------------------------------------
# end to end: generated humanoid BVH files through the command line


@pytest.mark.parametrize("case", range(6))
def test_fuzz_end_to_end(case, tmp_path, capsys):
    """A generated humanoid BVH (random proportions, frames, rate; some mutated) retargeted onto
    another: written, or refused in one line; the inputs unchanged."""
    from test_file_formats import stderr_lines

    from r2et_blender import cli

    rng = random.Random(SEED * 100 + case)
    skel = {"names": list(HUMANOID), "parents": list(HUMANOID_PARENT), "channels": [], "offsets": []}
    up = {"Spine": (0, 10, 0), "Spine1": (0, 10, 0), "Spine2": (0, 10, 0), "Neck": (0, 12, 0), "Head": (0, 10, 0),
          "LeftUpLeg": (9, -4, 0), "LeftLeg": (0, -42, 0), "LeftFoot": (0, -40, 0), "LeftToeBase": (0, -6, 12),
          "LeftShoulder": (4, 8, 0), "LeftArm": (12, 0, 0), "LeftForeArm": (26, 0, 0), "LeftHand": (24, 0, 0)}
    s = rng.uniform(0.6, 1.4)
    for name in HUMANOID:
        base = up.get(name.replace("Right", "Left"), (0, 95, 0))
        sign = -1 if name.startswith("Right") else 1
        skel["offsets"].append([sign * base[0] * s, base[1] * s, base[2] * s])
        skel["channels"].append(CHANNELS_POS + ["Zrotation", "Xrotation", "Yrotation"] if name == "Hips"
                                else ["Zrotation", "Xrotation", "Yrotation"])
    frames = rng.randint(1, 12)
    text = bvh_text(skel, frames, 1.0 / rng.choice([24, 30, 60]), rng)
    lines = text.split("\n")
    m = lines.index("MOTION")
    for k in range(m + 3, len(lines) - 1):  # small rotations: a standing figure
        vals = lines[k].split()
        lines[k] = " ".join(vals[:3] + [f"{float(v) / 10:.4f}" for v in vals[3:]])
    text = "\n".join(lines)
    kind = ["none", "none", "nan", "truncate", "frames_header", "extension"][case]
    content, suffix = mutate(text, kind, rng)
    src = tmp_path / f"gen{case}{suffix}"
    src.write_bytes(content)
    tgt = tmp_path / "gen_target.bvh"  # the same skeleton at rest (a T-pose) for three frames
    tgt_lines = bvh_text(skel, 3, 1 / 30, rng).split("\n")
    mt = tgt_lines.index("MOTION")
    for k in range(mt + 3, len(tgt_lines) - 1):
        tgt_lines[k] = " ".join(["0"] * len(tgt_lines[k].split()))
    tgt.write_text("\n".join(tgt_lines))
    sums = {p: sha(p) for p in (src, tgt)}
    out = tmp_path / "out" / "result.bvh"
    code = cli.main(["retarget", "-s", str(src), "-t", str(tgt), "-o", str(out), "-m", "copy", "-q"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code == 0:
        assert out.is_file() and stderr_lines(err) == []
    else:
        lines = stderr_lines(err)
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert not out.exists()
    if kind == "none":
        assert code == 0, err
    assert {p: sha(p) for p in (src, tgt)} == sums
