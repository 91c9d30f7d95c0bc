"""The embedded default: the project's demo motion played by a slim character and retargeted onto
a bulky one, written as .blend + .glb with a contact sheet (source beside result).

``python -m r2et_blender demo [--out DIR] [--performer FILE] [--target FILE] [--method auto]``
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
CHARACTERS = REPO_ROOT / "assets" / "characters"
DEFAULT_PERFORMER = "thin_woman"
DEFAULT_TARGET = "obese_man"


@dataclass
class DemoResult:
    blend: Path
    glb: Path
    sheet: Path | None
    method: str
    note: str
    summary: str


def _character_file(name_or_path: str | None, default: str) -> Path:
    if name_or_path and Path(name_or_path).suffix:
        return Path(name_or_path)
    path = CHARACTERS / f"{name_or_path or default}.glb"
    if not path.is_file():
        raise FileNotFoundError(f"bundled character {path.name} not found in {CHARACTERS}")
    return path


def run_demo(out: Path, *, performer: str | None = None, target: str | None = None,
             method: str = "auto", render: bool = True) -> DemoResult:
    import bpy

    from .blender import contact_sheet, file_io, key_writer, pipeline, scene_reader
    from .core import methods
    from .core.demo_motion import DEMO_SEGMENTS, demo_motion

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chosen, note = methods.resolve_method(method)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    perf_path = _character_file(performer, DEFAULT_PERFORMER)
    tgt_path = _character_file(target, DEFAULT_TARGET)
    source = file_io.pick_armature(file_io.import_file(perf_path), role="target", path=perf_path)
    tgt = file_io.pick_armature(file_io.import_file(tgt_path), role="target", path=tgt_path)
    source.name, tgt.name = f"performer_{perf_path.stem}", f"result_{tgt_path.stem}"
    source.location.x -= 0.55
    tgt.location.x += 0.55
    bpy.context.view_layer.update()

    # The performer plays the demo motion (its own skeleton: Copy from the canonical motion).
    performer_char = scene_reader.read_character(source)
    motion = demo_motion(performer_char.offsets)
    performance = methods.get_method("copy").retarget(motion, performer_char)
    key_writer.write_result(source, performer_char.rig, performance, action_name="r2et_demo", frame_start=1)

    report = pipeline.retarget_objects(source, tgt, method=chosen)
    start, end = scene_reader.action_range(tgt)
    scene.frame_start, scene.frame_end = int(start), int(round(end))
    blend = file_io.export_file(out / "demo.blend", tgt, [], (int(start), int(round(end))))
    glb = file_io.export_file(out / "demo.glb", tgt, scene_reader.skinned_meshes(tgt), (int(start), int(round(end))))
    sheet = None
    if render:
        frames = [1 + int(round(30 * (a + b) / 2)) for a, b in DEMO_SEGMENTS.values()]
        frames = sorted({1 + int(round(30 * DEMO_SEGMENTS["walk"][1])), *frames})
        label = methods.get_method(chosen).label
        sheet = out / "demo_contact_sheet.png"
        contact_sheet.render_contact_sheet(blend, sheet, frames, columns=len(frames),
                                           labels={source.name: "source", tgt.name: f"result ({label})"},
                                           size=384)
    return DemoResult(blend, glb, sheet, chosen, note, report.summary())


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="r2et demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--performer", default=None, help="bundled character name or a character file")
    ap.add_argument("--target", default=None, help="bundled character name or a character file")
    ap.add_argument("--method", default="auto")
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args(argv)
    try:
        res = run_demo(args.out, performer=args.performer, target=args.target, method=args.method,
                       render=not args.no_render)
    except Exception as exc:
        print(f"error: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}", file=sys.stderr)
        return 1
    if res.note:
        print(res.note)
    print(res.summary)
    for p in (res.blend, res.glb, res.sheet):
        if p is not None:
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
