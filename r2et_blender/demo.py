"""The embedded default: the project's demo motion played by a slim character and retargeted onto
a bulky one, written as .blend + .glb with a contact sheet (source beside result).

``python -m r2et_blender demo [--out DIR] [--performer FILE] [--target FILE] [--method auto]
[--weights FILE] [--readme-images DIR]``

When the method is R²ET it also renders two figures (:mod:`.figures.grids`):

- ``before_after.png``: the key poses (arms folded, hands on the belly, clapping) of the
  performer, the Copy result and the R²ET result, one labelled panel each (rows: poses);
- ``balance_sweep.png``: the paper's Fig. 8: the arms-folded pose of the R²ET result re-blended
  with the balance sliders' *Semantics only* (w = 0), learned and *Shape only* (w = 1) settings
  (:func:`.blender.balance.reblend_object` on copies of the result action).

``--readme-images DIR`` writes both (900 px wide) to DIR as well, e.g. ``docs/images``.
"""
from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .paths import CHARACTERS_DIR as CHARACTERS
DEFAULT_PERFORMER = "thin_woman"
DEFAULT_TARGET = "obese_man"

FIGURE_POSES = (("folded", "arms folded"), ("belly", "hands on belly"), ("clap", "clapping"))
"""(DEMO_SEGMENTS key, caption) of the before/after rows."""
SWEEP_POSE = "folded"
SWEEP = (("semantics", "Semantics only\nw = 0"), ("learned", "Learned w\n(the gate)"),
         ("shape", "Shape only\nw = 1"))
"""(balance preset, label) of the balance sweep's panels, left to right."""
FIGURE_PANEL = 300
"""Panel size (px) of the figures: three columns make them 900 px wide."""
FIGURE_CROP = (0.36, 1.0)
"""Band of the characters' height the figures show (the upper body, where the arms meet it)."""
COLORS = {"performer": (0.78, 0.78, 0.78), "copy": (0.86, 0.58, 0.52), "r2et": (0.55, 0.70, 0.88),
          "semantics": (0.88, 0.74, 0.45), "learned": (0.55, 0.70, 0.88), "shape": (0.60, 0.80, 0.58)}


@dataclass
class DemoResult:
    blend: Path
    glb: Path
    sheet: Path | None
    method: str
    note: str
    summary: str
    figures: dict[str, Path] = field(default_factory=dict)
    """``before_after`` / ``balance_sweep`` PNGs (R²ET only), in ``out``."""
    readme_images: dict[str, Path] = field(default_factory=dict)
    """The same PNGs copied to ``readme_images``."""
    timings: dict[str, float] = field(default_factory=dict)


def _character_file(name_or_path: str | None, default: str) -> Path:
    if name_or_path and Path(name_or_path).suffix:
        return Path(name_or_path)
    path = CHARACTERS / f"{name_or_path or default}.glb"
    if not path.is_file():
        raise FileNotFoundError(f"bundled character {path.name} not found in {CHARACTERS}")
    return path


def _frame(seconds: float) -> int:
    return 1 + int(round(30 * seconds))


def figure_frames() -> dict[str, int]:
    """Scene frame of each figure pose: the middle of a held pose; for the clap, its last key
    (hands together)."""
    from .core.demo_motion import DEMO_SEGMENTS

    out = {k: _frame((a + b) / 2) for k, (a, b) in DEMO_SEGMENTS.items()}
    out["clap"] = _frame(DEMO_SEGMENTS["clap"][1])
    return out


def _duplicate(scene, arm, name: str):
    """A copy of armature ``arm`` and of the meshes it deforms (sharing their data), the copies
    deformed by the new armature. The animation data (and action) is shared until reassigned."""
    from .blender import scene_reader

    meshes = scene_reader.skinned_meshes(arm)
    new = arm.copy()
    new.name = name
    scene.collection.objects.link(new)
    for m in meshes:
        mc = m.copy()
        mc.name = f"{name}_{m.name}"
        scene.collection.objects.link(mc)
        if mc.parent == arm:
            mc.parent = new
        for mod in mc.modifiers:
            if mod.type == "ARMATURE" and mod.object == arm:
                mod.object = new
    return new


def preset_settings(cache, preset: str):
    """The balance settings of a panel button (``balance_spec.PRESETS``) for a whole clip, as
    :class:`.blender.balance.Settings` for :func:`.blender.balance.reblend_object`: the buttons'
    own values (:func:`.core.balance_spec.preset_joints`, the run's strength where a button leaves
    k alone) without the add-on's registered slider properties, so this works from the command
    line too."""
    from .blender import balance
    from .core import balance_spec

    k = balance_spec.preset_values(preset, cache.strength)["strength"]
    return balance.static_settings(cache.num_frames, cache.strength if k is None else k,
                                   balance_spec.preset_joints(preset))


def _balanced_copy(scene, tgt, name: str, preset: str):
    """A copy of the R²ET result ``tgt`` with its own copy of the result action, re-blended with
    the balance preset ``preset`` (the real re-blend: cached intermediates → rotation keys)."""
    from .blender import balance

    dup = _duplicate(scene, tgt, name)
    action = tgt.animation_data.action.copy()  # the balance cache (an ID property) comes along
    action.name = f"{tgt.animation_data.action.name} [{preset}]"
    dup.animation_data.action = action
    slot = tgt.animation_data.action_slot
    dup.animation_data.action_slot = next(s for s in action.slots if s.identifier == slot.identifier)
    cache = balance.load_cache(action)
    balance.reblend_object(dup, preset_settings(cache, preset))
    return dup


def render_demo_figures(scene, source, tgt, out: Path, *, panel: int = FIGURE_PANEL) -> dict[str, Path]:
    """Stage the figures' characters (after demo.blend / demo.glb are written: they never see
    them) and render ``before_after.png`` and ``balance_sweep.png`` into ``out``."""
    import bpy

    from .blender import pipeline
    from .figures import grids as figures

    frames = figure_frames()
    copy_obj = _duplicate(scene, tgt, "figure_copy")
    pipeline.retarget_objects(source, copy_obj, method="copy")
    sweep = {preset: _balanced_copy(scene, tgt, f"figure_{preset}", preset) for preset, _ in SWEEP}
    for ob in (source, tgt, copy_obj, *sweep.values()):
        ob.location.x = 0.0  # one place: the panels' common camera frames each alike
    bpy.context.view_layer.update()
    columns = (("performer", source.name), ("Copy", copy_obj.name), ("R²ET", tgt.name))
    keys = ("performer", "copy", "r2et")
    ba_panels = [{"frame": frames[pose], "show": [obj], "label": title, "color": COLORS[key],
                  "caption": caption if c == 0 else ""}
                 for pose, caption in FIGURE_POSES
                 for c, ((title, obj), key) in enumerate(zip(columns, keys))]
    sweep_panels = [{"frame": frames[SWEEP_POSE], "show": [sweep[preset].name], "label": label,
                     "color": COLORS[preset]} for preset, label in SWEEP]
    specs = [{"out": "before_after.png", "columns": 3, "panel": [panel, panel], "crop": list(FIGURE_CROP),
              "panels": ba_panels},
             {"out": "balance_sweep.png", "columns": 3, "panel": [panel, round(panel * 1.1)],
              "crop": list(FIGURE_CROP), "panels": sweep_panels}]
    work = out / ".figures_stage"
    work.mkdir(parents=True, exist_ok=True)
    stage = work / "stage.blend"
    prefs = bpy.context.preferences.filepaths
    versions, prefs.save_version = prefs.save_version, 0
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(stage), copy=True)
    finally:
        prefs.save_version = versions
    try:
        pngs, _engine = figures.render_figures(stage, specs, out)
    finally:
        stage.unlink(missing_ok=True)
        work.rmdir()
    return {"before_after": pngs[0], "balance_sweep": pngs[1]}


def run_demo(out: Path, *, performer: str | None = None, target: str | None = None,
             method: str = "auto", render: bool = True, readme_images: Path | None = None,
             figure_panel: int = FIGURE_PANEL) -> DemoResult:
    """The demo; with R²ET (and ``render``) also its figures, copied to ``readme_images`` when
    given. ``readme_images`` without R²ET is an error (raised before anything is done)."""
    import bpy

    from .blender import file_io, key_writer, pipeline, scene_reader
    from .figures import contact_sheet
    from .core import methods
    from .core.demo_motion import DEMO_SEGMENTS, demo_motion
    from .core.errors import R2ETError

    timings = {}
    t0 = time.perf_counter()
    out = Path(out)
    chosen, note = methods.resolve_method(method)
    if readme_images is not None and not render:
        raise R2ETError("--readme-images needs rendering (drop --no-render)")
    if readme_images is not None and chosen != "r2et":
        raise R2ETError(f"--readme-images needs R²ET; the method is '{chosen}'" + (f" ({note})" if note else ""))
    out.mkdir(parents=True, exist_ok=True)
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

    timings["setup"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    report = pipeline.retarget_objects(source, tgt, method=chosen)
    timings["retarget"] = time.perf_counter() - t1
    start, end = scene_reader.action_range(tgt)
    scene.frame_start, scene.frame_end = int(start), int(round(end))
    blend = file_io.export_file(out / "demo.blend", tgt, [], (int(start), int(round(end))))
    glb = file_io.export_file(out / "demo.glb", tgt, scene_reader.skinned_meshes(tgt), (int(start), int(round(end))))
    sheet = None
    t1 = time.perf_counter()
    if render:
        frames = [1 + int(round(30 * (a + b) / 2)) for a, b in DEMO_SEGMENTS.values()]
        frames = sorted({1 + int(round(30 * DEMO_SEGMENTS["walk"][1])), *frames})
        label = methods.get_method(chosen).label
        sheet = out / "demo_contact_sheet.png"
        contact_sheet.render_contact_sheet(blend, sheet, frames, columns=len(frames),
                                           labels={source.name: "source", tgt.name: f"result ({label})"},
                                           size=384)
        timings["contact_sheet"] = time.perf_counter() - t1
    pngs, copies = {}, {}
    if render and chosen == "r2et":
        t1 = time.perf_counter()
        pngs = render_demo_figures(scene, source, tgt, out, panel=figure_panel)
        timings["figures"] = time.perf_counter() - t1
        if readme_images is not None:
            readme_images = Path(readme_images)
            readme_images.mkdir(parents=True, exist_ok=True)
            for key, p in pngs.items():
                copies[key] = Path(shutil.copyfile(p, readme_images / p.name))
    timings["total"] = time.perf_counter() - t0
    return DemoResult(blend, glb, sheet, chosen, note, report.summary(), pngs, copies, timings)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="r2et demo", description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--performer", default=None, help="bundled character name or a character file")
    ap.add_argument("--target", default=None, help="bundled character name or a character file")
    ap.add_argument("--method", default="auto")
    ap.add_argument("--weights", type=Path, default=None, metavar="FILE",
                    help="R²ET weights to use instead of the bundled ones (.pt, or .npz for the numpy backend)")
    ap.add_argument("--readme-images", type=Path, default=None, metavar="DIR",
                    help="also write before_after.png and balance_sweep.png to DIR (e.g. docs/images); needs R²ET")
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args(argv)
    try:
        if args.weights is not None:
            from .core import methods

            methods.set_backend("auto", weights_file=args.weights)
        res = run_demo(args.out, performer=args.performer, target=args.target, method=args.method,
                       render=not args.no_render, readme_images=args.readme_images)
    except Exception as exc:
        print(f"error: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}", file=sys.stderr)
        return 1
    if res.note:
        print(res.note)
    print(res.summary)
    for p in (res.blend, res.glb, res.sheet, *res.figures.values(), *res.readme_images.values()):
        if p is not None:
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
