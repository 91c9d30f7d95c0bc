"""Benchmark: one full retarget (read, infer, write) of 1,000 frames onto a bundled skinned
character through ``pipeline.retarget_objects``, per method, with seconds per stage.

Run: .venv/bin/python perf/full_retarget.py [--frames 1000] [--repeat 3] [--methods copy,r2et_torch,r2et_numpy]
     [--source thin_woman] [--target obese_man] [--target-vertices 15000] [--profile r2et_numpy]

The source (a bundled character, with its skinned mesh) plays the project's demo motion
(``core/demo_motion.py``, ~9 s at 30 fps, repeated to ``--frames``), keyed onto it by the key
writer; the target is another bundled character (13,492 vertices), its body mesh made denser to
``--target-vertices`` (default 15,000, the acceptance's "15k-vertex character"; 0 keeps it as
bundled): torso triangles are split into four with bmesh (``subdivide_edges``, one cut, grid
fill), which gives every new vertex the mean skin weights of its edge's two ends; the benchmark
checks that on every new edge vertex and prints the vertex count. R²ET runs with the bundled
``models/r2et_cpu.pt`` (and its ``.npz`` export for the numpy backend) when present, else with
a RANDOMLY INITIALISED cpu-preset network (speed only, never quality); the header says which.
Stages (from the pipeline's progress callback): checks (method, rigs), read (sampling the
action frame by frame, the source's rig), bodies (source and target meshes, φ), infer (the
method), readout (the panel's quality readout, only in ``+readout`` rows), write (the new
action, the balance cache). ``+animated`` rows: the target already plays an action while the
source is read (a re-run). Per stage the best of ``--repeat`` runs is printed, then the best and
the median total.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import _env  # Blender user folder, cache, sys.path (perf/_env.py)
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = _env.ROOT

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from r2et_blender.blender import file_io, key_writer, pipeline, scene_reader  # noqa: E402
from r2et_blender.core import methods  # noqa: E402
from r2et_blender.core.demo_motion import demo_motion  # noqa: E402
from r2et_blender.core.types import Motion  # noqa: E402
from r2et_blender.r2et import variants  # noqa: E402

CHARACTERS = ROOT / "assets" / "characters"
STAGES = ("checks", "read", "bodies", "infer", "readout", "write")
_STAGE_OF = {"start": "checks", "read": "read", "bodies": "bodies", "infer": "infer", "readout": "readout",
             "write": "readout"}
VARIANTS = {"animated": "the target already plays an action (a re-run)",
            "readout": "with the quality readout (the panel's default)"}


TORSO_GROUPS = ("Spine", "Spine1", "Spine2")
"""Vertex groups (Mixamo names without prefix) whose triangles :func:`densify` splits first."""


def densify(mesh_obj, target_vertices: int) -> int:
    """Split triangles of ``mesh_obj`` (torso first: all three corners weighted most to a
    :data:`TORSO_GROUPS` bone; then any) into four, with bmesh, until it has at least
    ``target_vertices`` vertices. Checks that every new vertex on a split edge has exactly the
    mean skin weights of the edge's two ends (bmesh interpolates the deform layer) and returns
    the number of vertices checked."""
    import bmesh

    groups = {g.index: g.name.split(":")[-1] for g in mesh_obj.vertex_groups}
    checked = 0
    while len(mesh_obj.data.vertices) < target_vertices:
        me = mesh_obj.data
        bm = bmesh.new()
        bm.from_mesh(me)
        deform = bm.verts.layers.deform.active
        n0 = len(bm.verts)

        def torso(v) -> bool:
            d = v[deform]
            return bool(d) and groups.get(max(d.keys(), key=d.__getitem__)) in TORSO_GROUPS

        faces = [f for f in bm.faces if len(f.verts) == 3 and all(torso(v) for v in f.verts)]
        faces += [f for f in bm.faces if len(f.verts) == 3 and not all(torso(v) for v in f.verts)]
        edges: dict = {}
        for f in faces:  # one new vertex per split edge
            if n0 + len(edges) >= target_vertices:
                break
            edges.update(dict.fromkeys(f.edges))
        if not edges:
            bm.free()
            raise RuntimeError(f"cannot densify '{mesh_obj.name}' (no triangles)")
        bmesh.ops.subdivide_edges(bm, edges=list(edges), cuts=1, use_grid_fill=True)
        bm.verts.ensure_lookup_table()
        for v in bm.verts[n0:]:
            ends = [e.other_vert(v) for e in v.link_edges if e.other_vert(v).index < n0]
            if len(ends) != 2:
                continue
            a, b, w = dict(ends[0][deform]), dict(ends[1][deform]), dict(v[deform])
            for g in set(a) | set(b) | set(w):
                if abs(w.get(g, 0.0) - 0.5 * (a.get(g, 0.0) + b.get(g, 0.0))) > 1e-6:
                    bm.free()
                    raise RuntimeError(f"'{mesh_obj.name}': a split vertex lost its interpolated skin weights")
            checked += 1
        bm.to_mesh(me)
        bm.free()
        me.update()
    return checked


def build_scene(source: str, target: str, frames: int, target_vertices: int = 0):
    """A fresh scene: ``source`` playing the demo motion (``frames`` frames), ``target`` still,
    its body densified to ``target_vertices`` (:func:`densify`; 0: as bundled)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    src = file_io.pick_armature(file_io.import_file(CHARACTERS / f"{source}.glb"), role="target")
    tgt = file_io.pick_armature(file_io.import_file(CHARACTERS / f"{target}.glb"), role="target")
    checked = 0
    body = max(scene_reader.skinned_meshes(tgt), key=lambda m: len(m.data.vertices))
    have = sum(len(m.data.vertices) for m in scene_reader.skinned_meshes(tgt))
    if target_vertices > have:
        checked = densify(body, len(body.data.vertices) + target_vertices - have)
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
    return src, tgt, checked, have


def r2et_weights() -> tuple[Path | None, str]:
    """The bundled ``r2et_cpu.pt`` (None when none ships) and how the header names the weights."""
    pt = variants.bundled(variants.BUNDLED_WEIGHTS)
    if pt is not None:
        return pt, f"R²ET weights: bundled {pt.relative_to(ROOT) if pt.is_relative_to(ROOT) else pt}"
    return None, (f"R²ET weights are RANDOM (no bundled {variants.BUNDLED_WEIGHTS}; cpu preset, untrained): "
                  "speed only, not quality")


def register_r2et(backend: str, workdir: Path) -> str:
    """Register ``r2et`` on ``backend`` (torch or numpy) with the bundled weights (the numpy
    backend: the bundled ``.npz``, else an export of the ``.pt``), else a randomly initialised
    cpu-preset network; returns a description."""
    import torch

    from r2et_blender.r2et.config import preset_config
    from r2et_blender.r2et.methods import NumpyR2ETMethod, R2ETMethod
    from r2et_blender.r2et.model_io import export_numpy, load_model
    from r2et_blender.r2et.numpy_networks import NumpyR2ET
    from r2et_blender.r2et.torch_model import R2ET

    pt, _ = r2et_weights()
    if pt is not None:
        model = load_model(pt)[0]
        label = pt.name
    else:
        torch.manual_seed(0)
        model = R2ET(preset_config("cpu")).eval()
        label = "random"
    n = sum(p.numel() for p in model.parameters())
    if backend == "torch":
        methods.register_method("r2et", lambda: R2ETMethod(model))
        return f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {n:,} parameters ({label})"
    npz = variants.bundled(variants.BUNDLED_NUMPY_WEIGHTS) if pt is not None else None
    if npz is None:
        npz = export_numpy(workdir / f"{label.removesuffix('.pt')}.npz", model)
    net = NumpyR2ET.load(npz)
    methods.register_method("r2et", lambda: NumpyR2ETMethod(net))
    return f"numpy {np.__version__}, {net.dtype.name}, {n:,} parameters ({npz.name})"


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
    ap.add_argument("--target-vertices", type=int, default=15000,
                    help="densify the target's body to at least this many skinned vertices (0: as bundled)")
    ap.add_argument("--profile", default="", help="a method to profile once with cProfile (top 20 by cumulative time)")
    args = ap.parse_args()

    src, tgt, checked, bundled = build_scene(args.source, args.target, args.frames, args.target_vertices)
    meshes = scene_reader.skinned_meshes(tgt)
    verts = sum(len(m.data.vertices) for m in meshes)
    src_verts = sum(len(m.data.vertices) for m in scene_reader.skinned_meshes(src))
    keep = {a.name for a in bpy.data.actions}
    dense = (f", densified from {bundled:,} by splitting torso triangles ({checked:,} new edge vertices, each with"
             " its edge's mean skin weights)") if checked else ""
    print(f"full retarget: {args.frames} frames of '{src.name}' ({len(src.data.bones)} bones, {src_verts:,}-vertex "
          f"skin) onto '{tgt.name}' ({len(tgt.data.bones)} bones, {len(meshes)} skinned mesh(es), {verts:,} "
          f"vertices{dense}); {args.repeat} runs")
    if any(m.strip().startswith("r2et_") for m in args.methods.split(",")):
        print(r2et_weights()[1])
    workdir = Path(tempfile.mkdtemp())
    rows = []
    for name in [m.strip() for m in args.methods.split(",") if m.strip()]:
        base, *variants = name.split("+")
        method, note = base, "; ".join(VARIANTS[v] for v in variants)
        if base.startswith("r2et_"):
            note = "; ".join(filter(None, (register_r2et(base.split("_", 1)[1], workdir), note)))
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
        best["median"] = statistics.median(r["total"] for r in runs)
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
    head = "method".ljust(15) + "".join(s.rjust(9) for s in (*STAGES, "total", "median"))
    print(head)
    for name, best, report, note in rows:
        print(name.ljust(15) + "".join(f"{best[s]:9.3f}" for s in (*STAGES, "total", "median"))
              + f"   {report.keys:,} keys" + (f"; {note}" if note else ""))
    print("seconds per stage (best of each stage over the runs); total: best total; median: median total")


if __name__ == "__main__":
    main()
