"""The benchmark's rendered contact sheet: for the traced window and pair, B played by Copy
beside B played by each other method, at frames where A's hand touches A's body."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core import methods as methods_mod
from ..core.methods import Copy
from ..core.types import Motion
from .runner import windows_of


def render_trace_sheet(results: dict, characters, motions, out: Path, max_frames: int = 4) -> Path | None:
    import bpy

    from ..blender import file_io, key_writer, scene_reader
    from ..figures import contact_sheet

    traces = results.get("traces") or {}
    if not traces:
        return None
    first = next(iter(traces.values()))
    a_name, b_name = first["pair"]
    by = {c.name: c for c in characters}
    B = by[b_name]
    if B.file is None:
        return None
    window = next(w for m in motions for w in windows_of(m.motion) if w.name == first["window"])
    A = by[a_name]
    perf = Copy().retarget(window, A.character)
    perf_motion = Motion(window.name, perf.rotations, perf.root_positions, window.fps, A.character.offsets,
                         source=A.character)
    frames = first["contact_frames"] or list(range(0, perf_motion.num_frames, 30))
    pick = [frames[int(i)] for i in np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round()]
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    labels = {}
    spacing = 1.2 * max(B.character.height * 0.6, 0.8)
    for i, name in enumerate(results["methods"]):
        method = methods_mod.get_method(name) if name in methods_mod.available_methods() else None
        if method is None:
            continue
        arm = file_io.pick_armature(file_io.import_file(B.file), role="target", path=B.file)
        arm.name = f"bench_{name}"
        arm.location.x += i * spacing
        bpy.context.view_layer.update()
        ch = scene_reader.read_character(arm)
        res = method.retarget(perf_motion, ch)  # each copy of B keeps its own place (its rest hips)
        key_writer.write_result(arm, ch.rig, res, action_name=f"bench_{name}", frame_start=1)
        labels[arm.name] = method.label
    blend = out / "contact_sheet.blend"
    file_io.export_file(blend, next(iter(bpy.data.objects)), [], (1, perf_motion.num_frames))
    sheet = out / "contact_sheet.png"
    contact_sheet.render_contact_sheet(blend, sheet, [1 + f for f in pick], columns=len(pick), labels=labels, size=384)
    blend.unlink()
    return sheet
