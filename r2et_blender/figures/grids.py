"""Figures: grids of labelled Workbench renders, one character (or several) per panel.

``python -m r2et_blender.figures.grids STAGE.blend SPEC.json``

A figure is a list of panels tiled row-major into one PNG; each panel renders only the meshes deformed
by the armatures it names (every other mesh of the figures is hidden) at one frame, with a label
at the top, an optional caption at the bottom left and a flat object colour. One orthographic
front camera (Blender -Y) is fitted per figure to the union of its panels' meshes, so that every
panel has the same scale and framing; ``crop`` keeps a band of that union's height (e.g. the
upper body: ``[0.4, 1.0]``). Characters meant to be compared should stand at the same place.

Rendering runs in a child process, like :mod:`.contact_sheet` (Workbench aborts the whole
process where no EGL is available); if Workbench fails there, Cycles on the CPU is tried.

Spec (JSON)::

    {"figures": [{"out": "before_after.png", "columns": 3, "panel": [300, 300], "crop": [0.4, 1.0],
                  "panels": [{"frame": 217, "show": ["performer"], "label": "performer",
                              "caption": "arms folded", "color": [0.8, 0.8, 0.8]}, ...]}]}
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from .contact_sheet import world_bounds

TEXT_SIZE = 0.06
"""Label text height as a share of the panel's height."""


def _meshes_of(scene, armature_name: str) -> list:
    """Mesh objects deformed by (or parented to) the named armature."""
    out = []
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        uses = any(m.type == "ARMATURE" and m.object is not None and m.object.name == armature_name
                   for m in ob.modifiers)
        if uses or (ob.parent is not None and ob.parent.name == armature_name):
            out.append(ob)
    return out




def _text(scene, name: str, size: float, align_x: str, align_y: str):
    import bpy

    curve = bpy.data.curves.new(name, "FONT")
    curve.size = size
    curve.align_x, curve.align_y = align_x, align_y
    ob = bpy.data.objects.new(name, curve)
    ob.rotation_euler = (math.radians(90), 0.0, 0.0)
    ob.color = (0.12, 0.12, 0.12, 1.0)
    scene.collection.objects.link(ob)
    return ob


def _setup_scene(scene, engine: str) -> None:
    import bpy

    scene.render.engine = engine
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    if scene.world is None:
        scene.world = bpy.data.worlds.new("r2et_figure_world")
    scene.world.color = (1.0, 1.0, 1.0)
    if engine == "CYCLES":
        scene.cycles.samples = 8
        scene.cycles.device = "CPU"
        scene.world.use_nodes = False
    else:
        scene.display.shading.light = "STUDIO"
        scene.display.shading.color_type = "OBJECT"
        scene.display.render_aa = "8"


def _render_figure(scene, fig: dict, out_dir: Path, index: int) -> None:
    """Runs inside the child process: camera, labels and one render per panel."""
    import bpy

    panels = fig["panels"]
    width, height = (int(v) for v in fig.get("panel", (300, 300)))
    scene.render.resolution_x, scene.render.resolution_y = width, height
    aspect = width / height
    shown = {name: _meshes_of(scene, name) for p in panels for name in p["show"]}
    for name, meshes in shown.items():
        if not meshes:
            raise RuntimeError(f"figure {fig['out']}: no mesh deformed by '{name}'")
    everything = {ob.name: ob for ob in scene.objects if ob.type == "MESH"}  # the panel's shown, the rest hidden
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for p in panels:
        a, b = world_bounds(scene, [ob for name in p["show"] for ob in shown[name]], int(p["frame"]))
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)

    # Vertical band of the union's height, room for the label's lines at the top.
    c0, c1 = fig.get("crop", (0.0, 1.0))
    bottom, top = lo[2] + c0 * (hi[2] - lo[2]), lo[2] + c1 * (hi[2] - lo[2])
    lines = max((str(p.get("label", "")).count("\n") + 1) if p.get("label") else 0 for p in panels)
    room = (lines * 1.25 + 0.5) * TEXT_SIZE if lines else 0.0
    view_h = 1.04 * (top - bottom) / (1.0 - room)
    view_w = view_h * aspect
    if 1.06 * (hi[0] - lo[0]) > view_w:  # too wide: keep the top, show more below
        view_w = 1.06 * (hi[0] - lo[0])
        view_h = view_w / aspect
    view_top = top + 0.02 * (top - bottom) + room * view_h
    cx, cz = (lo[0] + hi[0]) / 2, view_top - view_h / 2

    cam_data = bpy.data.cameras.new("r2et_figure_camera")
    cam_data.type = "ORTHO"
    cam_data.sensor_fit = "AUTO"
    cam_data.ortho_scale = max(view_w, view_h)
    cam_data.clip_end = 100.0
    cam = bpy.data.objects.new("r2et_figure_camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (cx, lo[1] - 10.0, cz)
    cam.rotation_euler = (math.radians(90), 0.0, 0.0)
    scene.camera = cam

    size = TEXT_SIZE * view_h
    label = _text(scene, "r2et_figure_label", size, "CENTER", "TOP")
    label.location = (cx, lo[1] - 0.5, view_top - 0.3 * size)
    caption = _text(scene, "r2et_figure_caption", 0.85 * size, "LEFT", "BOTTOM")
    caption.location = (cx - view_w / 2 + 0.4 * size, lo[1] - 0.5, view_top - view_h + 0.35 * size)

    for k, p in enumerate(panels):
        visible = {ob.name for name in p["show"] for ob in shown[name]}
        color = tuple(p.get("color", (0.8, 0.8, 0.8)))[:3]
        for name, ob in everything.items():
            ob.hide_render = name not in visible
            if name in visible:
                ob.color = (*color, 1.0)
        label.data.body = str(p.get("label", ""))
        caption.data.body = str(p.get("caption", ""))
        label.hide_render = not p.get("label")
        caption.hide_render = not p.get("caption")
        scene.frame_set(int(p["frame"]))
        scene.render.filepath = str(out_dir / f"figure{index:02d}_panel{k:03d}.png")
        bpy.ops.render.render(write_still=True)
    for ob in (cam, label, caption):
        bpy.data.objects.remove(ob)


def _child(stage: Path, spec: dict, out_dir: Path, engine: str) -> None:
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(stage))
    scene = bpy.context.scene
    _setup_scene(scene, engine)
    hidden = {ob.name: ob.hide_render for ob in scene.objects}
    for i, fig in enumerate(spec["figures"]):
        _render_figure(scene, fig, out_dir, i)
        for name, flag in hidden.items():
            if name in scene.objects:
                scene.objects[name].hide_render = flag


LEVELS = 64
"""Grey levels per channel of the saved figures: smooth shading posterized to 6 bits shows no
banding at this size and keeps a 900 × 900 figure well under 300 KB."""


def tile(images: list[Path], out: Path, columns: int, *, levels: int | None = LEVELS) -> Path:
    """Tile equally sized PNGs into one RGB PNG (row-major, top-left first) with bpy's image API,
    ``levels`` values per channel (None: all 256), at the strongest PNG compression."""
    import bpy

    from .contact_sheet import tiled_pixels

    sheet = tiled_pixels(images, columns)
    rows_h, cols_w = sheet.shape[:2]
    if levels:
        step = 255.0 / (levels - 1)
        sheet[..., :3] = np.round(np.round(sheet[..., :3] * 255.0 / step) * step) / 255.0
    sheet[..., 3] = 1.0
    img = bpy.data.images.new("r2et_figure", cols_w, rows_h, alpha=False)
    img.pixels.foreach_set(np.ascontiguousarray(sheet.ravel(), dtype=np.float32))
    out.parent.mkdir(parents=True, exist_ok=True)
    # save_render: the only image save that takes PNG settings (RGB, compression); a scratch
    # scene with the Standard view transform writes the pixels unchanged.
    scratch = bpy.data.scenes.new("r2et_figure_save")
    try:
        scratch.view_settings.view_transform = "Standard"
        scratch.view_settings.look = "None"
        settings = scratch.render.image_settings
        settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGB", "8"
        settings.compression = 100
        img.save_render(filepath=str(out), scene=scratch)
    finally:
        bpy.data.scenes.remove(scratch)
        bpy.data.images.remove(img)
    return out


def render_figures(stage: Path, figures: list[dict], out_dir: Path, *, timeout: float = 600) -> tuple[list[Path], str]:
    """Render ``figures`` (see the module docstring; each ``out`` relative to ``out_dir``) of the
    saved scene ``stage`` in a child process and tile each into its PNG. Returns (the PNGs, the
    engine that worked: "BLENDER_WORKBENCH" or "CYCLES")."""
    out_dir = Path(out_dir)
    work = out_dir / ".figure_panels"
    work.mkdir(parents=True, exist_ok=True)
    spec_file = work / "spec.json"
    spec_file.write_text(json.dumps({"figures": figures}))
    expected = sum(len(f["panels"]) for f in figures)
    errors = []
    try:
        for engine in ("BLENDER_WORKBENCH", "CYCLES"):
            for old in work.glob("*.png"):
                old.unlink()
            cmd = [sys.executable, "-m", "r2et_blender.figures.grids", "--child", str(stage), str(spec_file),
                   "--panels", str(work), "--engine", engine]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  cwd=Path(__file__).resolve().parents[2])
            if proc.returncode == 0 and len(list(work.glob("figure*_panel*.png"))) == expected:
                outs = []
                for i, fig in enumerate(figures):
                    pngs = sorted(work.glob(f"figure{i:02d}_panel*.png"))
                    outs.append(tile(pngs, out_dir / fig["out"], int(fig.get("columns", len(pngs)))))
                return outs, engine
            tail = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:]
            errors.append(f"{engine}: exit {proc.returncode}: {tail}")
    finally:
        for p in work.iterdir():
            p.unlink()
        work.rmdir()
    raise RuntimeError("could not render the figures (" + "; ".join(errors) + ")")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render labelled figure grids of a .blend")
    ap.add_argument("stage", type=Path)
    ap.add_argument("spec", type=Path, help="JSON: {\"figures\": [...]} (see the module docstring)")
    ap.add_argument("--out", type=Path, default=Path("."), help="folder for the figures' PNGs")
    ap.add_argument("--engine", default="BLENDER_WORKBENCH")
    ap.add_argument("--panels", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    spec = json.loads(args.spec.read_text())
    if args.child:
        _child(args.stage, spec, args.panels, args.engine)
        return 0
    outs, engine = render_figures(args.stage, spec["figures"], args.out)
    for p in outs:
        print(f"{p} ({engine})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
