"""Contact sheets: Workbench renders of chosen frames of a .blend, tiled into one PNG.

``python -m r2et_blender.figures.contact_sheet FILE.blend OUT.png --frames 10 50 90 [--columns 3]``

Rendering runs in a child process (Workbench aborts the whole process where no EGL is
available); if Workbench fails there, Cycles on the CPU is tried. The camera is orthographic,
looking at the characters from the front (Blender -Y), fitted to their meshes over the frames.
Objects named in ``--labels`` get a text label floating above them.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np


def world_bounds(scene, meshes, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) world corner (Blender's frame, metres) of the evaluated ``meshes`` at
    ``frame`` (the scene is left at that frame)."""
    import bpy

    scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for ob in meshes:
        ev = ob.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        m = np.array(ob.matrix_world)
        co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        lo, hi = np.minimum(lo, co.min(0)), np.maximum(hi, co.max(0))
    return lo, hi


def _fit_camera(scene, meshes, frames) -> None:
    import bpy

    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for f in frames:
        f_lo, f_hi = world_bounds(scene, meshes, f)
        lo, hi = np.minimum(lo, f_lo), np.maximum(hi, f_hi)
    centre = (lo + hi) / 2
    cam_data = bpy.data.cameras.new("r2et_sheet_camera")
    cam_data.type = "ORTHO"
    width, height = hi[0] - lo[0], hi[2] - lo[2] + 0.25
    aspect = scene.render.resolution_x / scene.render.resolution_y
    cam_data.ortho_scale = 1.08 * max(width, height * aspect)
    cam_data.clip_end = 100.0
    cam = bpy.data.objects.new("r2et_sheet_camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (centre[0], lo[1] - 10.0, centre[2] + 0.1)
    cam.rotation_euler = (math.radians(90), 0.0, 0.0)
    scene.camera = cam
    return hi


def _labels(scene, labels: dict[str, str], top: float) -> None:
    import bpy

    for name, text in labels.items():
        ob = bpy.data.objects.get(name)
        if ob is None:
            continue
        curve = bpy.data.curves.new(f"label_{name}", "FONT")
        curve.body = text
        curve.align_x = "CENTER"
        curve.size = 0.12
        label = bpy.data.objects.new(f"label_{name}", curve)
        scene.collection.objects.link(label)
        x = ob.matrix_world.translation.x
        meshes = [m for m in scene.objects if m.type == "MESH" and m.parent == ob]
        if meshes:
            xs = []
            for m in meshes:
                co = np.empty(len(m.data.vertices) * 3, dtype=np.float32)
                m.data.vertices.foreach_get("co", co)
                xs.append((co.reshape(-1, 3) @ np.array(m.matrix_world)[:3, :3].T)[:, 0] + m.matrix_world.translation.x)
            x = float(np.mean(np.concatenate(xs)))
        label.location = (x, -1.0, top + 0.1)
        label.rotation_euler = (math.radians(90), 0.0, 0.0)


def _render_child(blend: Path, out_dir: Path, frames: list[int], engine: str, labels: dict[str, str], size: int) -> None:
    """Runs inside the child process: open the file, set up camera and light, render frames."""
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.render.engine = engine
    scene.render.resolution_x, scene.render.resolution_y = size, size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    if engine == "CYCLES":
        scene.cycles.samples = 8
        scene.cycles.device = "CPU"
    else:
        scene.display.shading.light = "STUDIO"
        scene.display.shading.color_type = "OBJECT"
    meshes = [ob for ob in scene.objects if ob.type == "MESH" and ob.visible_get()]
    top = _fit_camera(scene, meshes, frames)[2]
    _labels(scene, labels, top)
    for f in frames:
        scene.frame_set(f)
        scene.render.filepath = str(out_dir / f"frame_{f:05d}.png")
        bpy.ops.render.render(write_still=True)


def tiled_pixels(images: list[Path], columns: int) -> np.ndarray:
    """Equally sized PNGs tiled row-major (top-left first) into one RGBA float array (H, W, 4) in
    Blender's pixel order (bottom row first), read with bpy's image API."""
    import bpy

    tiles = []
    for p in images:
        im = bpy.data.images.load(str(p))
        w, h = im.size
        tiles.append(np.array(im.pixels[:], dtype=np.float32).reshape(h, w, 4))
        bpy.data.images.remove(im)
    h, w = tiles[0].shape[:2]
    rows = math.ceil(len(tiles) / columns)
    sheet = np.ones((rows * h, columns * w, 4), dtype=np.float32)
    for i, t in enumerate(tiles):
        r, c = divmod(i, columns)
        # Blender images start at the bottom row: the first tile goes to the top.
        y0 = (rows - 1 - r) * h
        sheet[y0:y0 + h, c * w:(c + 1) * w] = t
    return sheet


def tile(images: list[Path], out: Path, columns: int) -> Path:
    """Tile equally sized PNGs into one PNG (row-major, top-left first), with bpy's image API."""
    import bpy

    sheet = tiled_pixels(images, columns)
    rows_h, cols_w = sheet.shape[:2]
    img = bpy.data.images.new("r2et_contact_sheet", cols_w, rows_h, alpha=True)
    img.pixels.foreach_set(sheet.ravel())
    img.filepath_raw = str(out)
    img.file_format = "PNG"
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save()
    bpy.data.images.remove(img)
    return out


def render_contact_sheet(blend: Path, out: Path, frames: list[int], *, columns: int = 3,
                         labels: dict[str, str] | None = None, size: int = 512, timeout: float = 600) -> str:
    """Render ``frames`` of ``blend`` in a child process and tile them into ``out``.

    Returns the engine that worked ("BLENDER_WORKBENCH" or "CYCLES").
    """
    out = Path(out)
    work = out.parent / f".{out.stem}_frames"
    work.mkdir(parents=True, exist_ok=True)
    errors = []
    for engine in ("BLENDER_WORKBENCH", "CYCLES"):
        for old in work.glob("*.png"):
            old.unlink()
        cmd = [sys.executable, "-m", "r2et_blender.figures.contact_sheet", "--child", str(blend), str(work),
               "--engine", engine, "--frames", *map(str, frames), "--labels", json.dumps(labels or {}),
               "--size", str(size)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=Path(__file__).resolve().parents[2])
        pngs = sorted(work.glob("frame_*.png"))
        if proc.returncode == 0 and len(pngs) == len(frames):
            tile(pngs, out, columns)
            for p in pngs:
                p.unlink()
            work.rmdir()
            return engine
        errors.append(f"{engine}: exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:] }")
    raise RuntimeError("could not render the contact sheet (" + "; ".join(errors) + ")")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render a contact sheet of a .blend")
    ap.add_argument("blend", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, nargs="+", required=True)
    ap.add_argument("--columns", type=int, default=3)
    ap.add_argument("--labels", default="{}", help='JSON: {"object name": "label"}')
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--engine", default="BLENDER_WORKBENCH")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _render_child(args.blend, args.out, args.frames, args.engine, json.loads(args.labels), args.size)
        return 0
    engine = render_contact_sheet(args.blend, args.out, args.frames, columns=args.columns,
                                  labels=json.loads(args.labels), size=args.size)
    print(f"{args.out} ({engine})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
