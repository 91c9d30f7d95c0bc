"""Benchmark: a whole command-line ``retarget`` process per clip, R²ET against Copy.

Run: .venv/bin/python benchmarks/process_ratio.py [--frames 300] [--repeat 3] [--backends torch,numpy]
     [--source thin_woman] [--target obese_man]

Writes a ``--frames``-frame clip (the bundled ``--source`` character playing the project's demo
motion, ``core/demo_motion.py``, saved as a .blend) to a temporary folder, then times
``python -m r2et_blender retarget -s CLIP -t assets/characters/TARGET.glb -o OUT.blend -m METHOD -q``
as separate processes (import of bpy, reading both files, the method, writing the .blend): Copy,
then R²ET on each backend. All runs share one ``XDG_CACHE_HOME``, as a user's runs do: R²ET's
first process builds the target's per-character preparation (``core/prep_cache.py``) and is
reported apart as "cold"; the best and median of ``--repeat`` warm runs follow, and their ratio
to Copy's. One thread per process (``OMP_NUM_THREADS=1``).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHARACTERS = ROOT / "assets" / "characters"


def write_clip(source: str, frames: int, path: Path) -> None:
    """Run in a child process (a fresh bpy): the clip as a .blend."""
    code = f"""
import sys
sys.path.insert(0, {str(ROOT)!r})
import bpy, numpy as np
from r2et_blender.blender import file_io, key_writer, scene_reader
from r2et_blender.core import methods
from r2et_blender.core.demo_motion import demo_motion
from r2et_blender.core.types import Motion
bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = 30, 1.0
arm = file_io.pick_armature(file_io.import_file({str(CHARACTERS / f"{source}.glb")!r}), role="target")
performer = scene_reader.read_character(arm)
demo = demo_motion(performer.offsets)
reps = -(-{frames} // demo.num_frames)
motion = Motion("clip", np.concatenate([demo.rotations] * reps)[:{frames}],
                np.concatenate([demo.root_positions] * reps)[:{frames}], demo.fps, demo.offsets)
played = methods.get_method("copy").retarget(motion, performer)
key_writer.write_result(arm, performer.rig, played, action_name="clip", frame_start=1)
scene.frame_start, scene.frame_end = 1, {frames}
bpy.ops.wm.save_as_mainfile(filepath={str(path)!r})
"""
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, env=_env(path.parent / "cache"))


def _env(cache: Path) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", XDG_CACHE_HOME=str(cache))
    env.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), env.get("PYTHONPATH"))))
    return env


def run(clip: Path, target: Path, out: Path, method: str, backend: str | None, cache: Path) -> float:
    cmd = [sys.executable, "-m", "r2et_blender", "retarget", "-s", str(clip), "-t", str(target), "-o", str(out),
           "-m", method, "-q"] + (["--backend", backend] if backend else [])
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=_env(cache), cwd=ROOT)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backends", default="torch,numpy")
    ap.add_argument("--source", default="thin_woman")
    ap.add_argument("--target", default="obese_man")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp())
    clip = work / "clip.blend"
    write_clip(args.source, args.frames, clip)
    target = CHARACTERS / f"{args.target}.glb"
    cache = work / "cache"
    print(f"process ratio: `python -m r2et_blender retarget` of a {args.frames}-frame clip ('{args.source}' playing "
          f"the demo motion) onto {target.name}; {args.repeat} warm runs each; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    copy = [run(clip, target, work / "copy.blend", "copy", None, cache) for _ in range(args.repeat)]
    rows = [("copy", None, copy)]
    for backend in [b.strip() for b in args.backends.split(",") if b.strip()]:
        for f in cache.glob("**/contact-*.npz"):
            f.unlink()  # cold: no preparation stored yet
        cold = run(clip, target, work / "r2et_cold.blend", "r2et", backend, cache)
        warm = [run(clip, target, work / f"r2et_{backend}.blend", "r2et", backend, cache) for _ in range(args.repeat)]
        rows.append((f"r2et ({backend})", cold, warm))
    print(f"{'method':16s}{'cold':>8s}{'best':>8s}{'median':>8s}{'best ÷ copy':>13s}{'median ÷ copy':>15s}")
    cb, cm = min(copy), statistics.median(copy)
    for name, cold, times in rows:
        b, m = min(times), statistics.median(times)
        print(f"{name:16s}{'' if cold is None else f'{cold:.2f}':>8s}{b:8.2f}{m:8.2f}{b / cb:13.2f}{m / cm:15.2f}")
    print("seconds per process (cold: the first R²ET run, which builds and stores the target's preparation)")


if __name__ == "__main__":
    main()
