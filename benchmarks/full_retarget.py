"""Benchmark: one full retarget (read, infer, write) of 1,000 frames onto a bundled skinned
character through ``pipeline.retarget_objects``, per method, with seconds per stage.

Run: .venv/bin/python benchmarks/full_retarget.py [--frames 1000] [--repeat 3] [--methods copy,r2et_torch,r2et_numpy]
     [--source thin_woman] [--target obese_man] [--profile r2et_numpy]

The source (a bundled character, with its skinned mesh) plays the project's demo motion
(``core/demo_motion.py``, ~9 s at 30 fps, repeated to ``--frames``), keyed onto it by the key
writer; the target is another bundled character (13,492 vertices). R²ET runs with a RANDOMLY
INITIALISED cpu-preset network (no trained weights ship yet): the numbers measure speed only,
never quality. Stages (from the pipeline's progress callback): checks (method, rigs), read
(sampling the action frame by frame, the source's rig), bodies (source and target meshes, φ),
infer (the method), readout (the panel's quality readout, only in ``+readout`` rows), write (the
new action). ``+animated`` rows: the target already plays an action while the source is read
(a re-run). The best of ``--repeat`` runs is printed per stage.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp())
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from r2et_blender.blender import file_io, key_writer, pipeline, scene_reader  # noqa: E402
from r2et_blender.core import methods  # noqa: E402
from r2et_blender.core.demo_motion import demo_motion  # noqa: E402
from r2et_blender.core.types import Motion  # noqa: E402

CHARACTERS = ROOT / "assets" / "characters"
STAGES = ("checks", "read", "bodies", "infer", "readout", "write")
_STAGE_OF = {"start": "checks", "read": "read", "bodies": "bodies", "infer": "infer", "readout": "readout",
             "write": "readout"}
VARIANTS = {"animated": "the target already plays an action (a re-run)",
            "readout": "with the quality readout (the panel's default)"}


def build_scene(source: str, target: str, frames: int):
    """A fresh scene: ``source`` playing the demo motion (``frames`` frames), ``target`` still."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    src = file_io.pick_armature(file_io.import_file(CHARACTERS / f"{source}.glb"), role="target")
    tgt = file_io.pick_armature(file_io.import_file(CHARACTERS / f"{target}.glb"), role="target")
    src.name, tgt.name = f"performer_{source}", f"target_{target}"
    src.location.x -= 0.6
    tgt.location.x += 0.6
    bpy.context.view_layer.update()
    performer = scene_reader.read_character(src)
    demo = demo_motion(performer.offsets)
    reps = -(-frames // demo.num_frames)
    motion = Motion("bench_motion", np.concatenate([demo.rotations] * reps)[:frames],
                    np.concatenate([demo.root_positions] * reps)[:frames], demo.fps, demo.offsets)
    played = methods.get_method("copy").retarget(motion, performer)
    key_writer.write_result(src, performer.rig, played, action_name="bench_motion", frame_start=1)
    src.animation_data.action.use_fake_user = True
    return src, tgt


def register_random_r2et(backend: str, workdir: Path) -> str:
    """Register ``r2et`` with a randomly initialised cpu-preset network on ``backend``
    (torch or numpy); returns a description."""
    import torch

    from r2et_blender.core.model import R2ET, R2ETMethod, preset_config
    from r2et_blender.core.model_io import export_numpy
    from r2et_blender.core.numpy_model import NumpyR2ET, NumpyR2ETMethod

    torch.manual_seed(0)
    model = R2ET(preset_config("cpu")).eval()
    n = sum(p.numel() for p in model.parameters())
    if backend == "torch":
        methods.register_method("r2et", lambda: R2ETMethod(model))
        return f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {n:,} parameters"
    net = NumpyR2ET.load(export_numpy(workdir / "random_cpu.npz", model))
    methods.register_method("r2et", lambda: NumpyR2ETMethod(net))
    return f"numpy {np.__version__}, {n:,} parameters"


def timed_run(src, tgt, method: str, readout: bool = False) -> tuple[dict[str, float], object]:
    """One retarget; seconds per stage from the progress callback, and the report."""
    marks: list[tuple[str, float]] = []
    t0 = time.perf_counter()
    report = pipeline.retarget_objects(src, tgt, method=method, readout=readout,
                                       progress=lambda p: marks.append((p.stage, time.perf_counter())))
    end = time.perf_counter()
    stages = dict.fromkeys(STAGES, 0.0)
    last = t0
    for stage, t in marks:
        stages[_STAGE_OF[stage]] += t - last
        last = t
    stages["write"] += end - last
    stages["total"] = end - t0
    return stages, report


def reset_target(tgt, action_names: set[str], animated: bool = False) -> None:
    """Drop the actions a run wrote (keeps the scene the same for the next run); ``animated``:
    the target plays a result of its own (written once, kept)."""
    ad = tgt.animation_data or tgt.animation_data_create()
    ad.action = bpy.data.actions.get("previous result") if animated else None
    for a in list(bpy.data.actions):
        if a.name not in action_names and a.name != "previous result":
            bpy.data.actions.remove(a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--methods", default="copy,r2et_torch,r2et_numpy,copy+animated,copy+readout",
                    help="copy, r2et_torch, r2et_numpy; +animated: " + VARIANTS["animated"]
                    + "; +readout: " + VARIANTS["readout"])
    ap.add_argument("--source", default="thin_woman")
    ap.add_argument("--target", default="obese_man")
    ap.add_argument("--profile", default="", help="a method to profile once with cProfile (top 20 by cumulative time)")
    args = ap.parse_args()

    src, tgt = build_scene(args.source, args.target, args.frames)
    meshes = scene_reader.skinned_meshes(tgt)
    verts = sum(len(m.data.vertices) for m in meshes)
    src_verts = sum(len(m.data.vertices) for m in scene_reader.skinned_meshes(src))
    keep = {a.name for a in bpy.data.actions}
    print(f"full retarget: {args.frames} frames of '{src.name}' ({len(src.data.bones)} bones, {src_verts:,}-vertex "
          f"skin) onto '{tgt.name}' ({len(tgt.data.bones)} bones, {verts:,}-vertex skin); best of {args.repeat} runs")
    print("R²ET weights are RANDOM (cpu preset, untrained): speed only, not quality")
    workdir = Path(tempfile.mkdtemp())
    rows = []
    for name in [m.strip() for m in args.methods.split(",") if m.strip()]:
        base, *variants = name.split("+")
        method, note = base, "; ".join(VARIANTS[v] for v in variants)
        if base.startswith("r2et_"):
            note = "; ".join(filter(None, (register_random_r2et(base.split("_", 1)[1], workdir), note)))
            method = "r2et"
        animated = "animated" in variants
        if animated and "previous result" not in bpy.data.actions:
            pipeline.retarget_objects(src, tgt, method="copy", action_name="previous result")
        reset_target(tgt, keep, animated)
        runs = []
        for _ in range(args.repeat):
            stages, report = timed_run(src, tgt, method, readout="readout" in variants)
            runs.append(stages)
            reset_target(tgt, keep, animated)
        best = {k: min(r[k] for r in runs) for k in runs[0]}
        rows.append((name, best, report, note))
        if args.profile == name:
            import cProfile
            import pstats

            prof = cProfile.Profile()
            prof.enable()
            pipeline.retarget_objects(src, tgt, method=method, readout="readout" in variants)
            prof.disable()
            reset_target(tgt, keep, animated)
            print(f"--- profile of {name} ---")
            pstats.Stats(prof).sort_stats("cumulative").print_stats(20)
    head = "method".ljust(15) + "".join(s.rjust(9) for s in (*STAGES, "total"))
    print(head)
    for name, best, report, note in rows:
        print(name.ljust(15) + "".join(f"{best[s]:9.3f}" for s in (*STAGES, "total"))
              + f"   {report.keys:,} keys" + (f"; {note}" if note else ""))
    print("seconds per stage (best of each stage over the runs; total: best total)")


if __name__ == "__main__":
    main()
