"""Benchmark: the balance slider path (re-blend of cached R²ET intermediates + rewrite of the
rotation keys of the bones the blend moves) for 1,000 frames. Target (issue #16): ≤ 10 ms.

Run: .venv/bin/python perf/reblend.py [--frames 1000] [--repeat 20] [--convention mixamo]
Builds a synthetic test character (tests/rigs.py, fingers and twist bones included), writes a
synthetic R²ET result (q_sem, q_shape on the 10 shape joints, gate w) through the key writer and
the balance cache exactly as ``pipeline.retarget_objects`` does, then times slider moves
through their update callback (one joint's gain: its bone's curves change; the strength: every
moved bone's curves change), the Re-blend button's forced rewrite of every moved curve
(``balance.reblend_object(force=True)``), a re-blend where nothing changed, and the forced
rewrite with animated settings (strength and two joints keyed). A slider rewrites only the
curves whose keys change (``blender/balance_keys.py``). The bpy module has no event loop, so
the slider rows are timed twice: handles recalculated with the keys (what ``blender -b`` does),
and as in the UI, handles deferred until the slider rests (``balance_keys.defer_without_event_loop``;
the deferred recalculation, once after the last move, is timed on its own).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import _env  # noqa: F401  (Blender user folder, cache, sys.path: perf/_env.py)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import r2et_blender  # noqa: E402
from r2et_blender.blender import balance, balance_keys, key_writer, scene_reader  # noqa: E402
from r2et_blender.core import quaternion as Q  # noqa: E402
from r2et_blender.core import skeleton as S  # noqa: E402
from r2et_blender.core.blend import blend_numpy  # noqa: E402
from r2et_blender.core.types import RetargetResult  # noqa: E402


def synthetic_result(rig, t: int, seed: int = 0) -> RetargetResult:
    rng = np.random.default_rng(seed)
    q_sem = Q.normalize(Q.identity((t, 22)) + 0.2 * rng.normal(size=(t, 22, 4)))
    q_shape = q_sem.copy()
    dq = Q.normalize(Q.identity((t, len(S.SHAPE_JOINTS))) + 0.3 * rng.normal(size=(t, len(S.SHAPE_JOINTS), 4)))
    q_shape[:, S.SHAPE_JOINTS] = Q.multiply(q_sem[:, S.SHAPE_JOINTS], dq)
    w = rng.uniform(size=(t, 22))
    root = np.cumsum(0.01 * rng.normal(size=(t, 3)), axis=0) + rig.tpose_offsets[0]
    return RetargetResult("r2et", blend_numpy(q_sem, q_shape, w, 0.8), root, fps=30.0,
                          info={"q_sem": q_sem, "q_shape": q_shape, "w": w, "strength": 0.8,
                                "joint_weights": None, "joint_modes": None})


def timed(fn, repeat: int) -> tuple[list[float], list[float]]:
    """(wall seconds, process seconds) of ``repeat`` calls: on a loaded machine the process time
    says what the call itself costs."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def line(label: str, times: tuple[list[float], list[float]]) -> str:
    wall, cpu = times
    return (f"  {label}: best {min(wall) * 1000:.1f} ms, median {statistics.median(wall) * 1000:.1f} ms "
            f"(process time: best {min(cpu) * 1000:.1f} ms, median {statistics.median(cpu) * 1000:.1f} ms)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--convention", default="mixamo", choices=("mixamo", "ue", "rigify"))
    args = ap.parse_args()
    import rigs

    r2et_blender.register()  # the balance settings (Object.r2et_balance) and their callbacks
    bpy.ops.wm.read_homefile(use_empty=True)
    arm, _ = rigs.build_character(args.convention, "T", with_mesh=False)
    rig = scene_reader.read_rig(arm)
    t = args.frames
    result = synthetic_result(rig, t)
    written = key_writer.write_result(arm, rig, result, action_name="bench", frame_start=1.0)
    t0 = time.perf_counter()
    note = balance.store_result(arm, written.action, rig, result, frame_start=1.0,
                                scene_fps=bpy.context.scene.render.fps / bpy.context.scene.render.fps_base)
    stored = time.perf_counter() - t0
    assert not note, note
    cache = balance.load_cache(written.action)
    settings = arm.r2et_balance
    rep = balance.reblend_object(arm)
    print(f"re-blend: {t} frames, {len(rig.bone_names)}-bone {args.convention} rig, {rep.bones} bones rewritten "
          f"({rep.keys} keys; {len(cache.rig.bone_names)} bones posed)")
    print(f"  storing the cache after the run (pipeline hook): {stored * 1000:.1f} ms")
    def rewritten(move) -> int:
        """F-curves one settings change rewrites (their records in the cache change)."""
        before = json.loads(written.action[balance.CACHE_KEY]["written"])
        move()
        after = json.loads(written.action[balance.CACHE_KEY]["written"])
        return sum(after[k] != before.get(k) for k in after)

    n_joint = rewritten(lambda: setattr(settings.LeftArm, "gain", 1.1))
    n_strength = rewritten(lambda: setattr(settings, "strength", 0.75))
    values = iter(np.linspace(0.0, 2.0, args.repeat))
    joint = timed(lambda: setattr(settings.LeftArm, "gain", float(next(values))), args.repeat)
    assert settings.status == "", settings.status
    print(line(f"slider move, one joint (LeftArm gain: {n_joint} curves rewritten)", joint))
    values = iter(np.linspace(0.1, 0.95, args.repeat))  # its range is [0, 1]
    strength = timed(lambda: setattr(settings, "strength", float(next(values))), args.repeat)
    assert settings.status == "", settings.status
    print(line(f"slider move, strength ({n_strength} curves rewritten)", strength))
    balance_keys.defer_without_event_loop = True
    values = iter(np.linspace(0.0, 2.0, args.repeat))
    joint_ui = timed(lambda: setattr(settings.LeftArm, "gain", float(next(values))), args.repeat)
    print(line("slider move as in the UI (handles once it rests), one joint", joint_ui))
    values = iter(np.linspace(0.1, 0.95, args.repeat))
    strength_ui = timed(lambda: setattr(settings, "strength", float(next(values))), args.repeat)
    assert settings.status == "", settings.status
    print(line("slider move as in the UI (handles once it rests), strength", strength_ui))
    values = iter(np.linspace(0.95, 0.1, args.repeat))
    rest = timed(lambda: (setattr(settings, "strength", float(next(values))), balance_keys.flush_handles()),
                 args.repeat)
    print(line("  ... the strength move and the handles when it rests, together", rest))
    balance_keys.defer_without_event_loop = False
    forced = timed(lambda: balance.reblend_object(arm, force=True), args.repeat)
    print(line("Re-blend button (reblend_object(force=True): every moved curve)", forced))
    same = timed(lambda: balance.reblend_object(arm), args.repeat)
    print(line("re-blend, nothing changed (reblend_object: no curve rewritten)", same))
    # Animated settings: strength and two joints keyed over the clip.
    settings.keyframe_insert("strength", frame=1)
    settings.LeftArm.keyframe_insert("gain", frame=1)
    settings.RightForeArm.keyframe_insert("mode", frame=1)
    settings.strength, settings.LeftArm.gain, settings.RightForeArm.mode = 0.2, 1.5, "fixed"
    settings.keyframe_insert("strength", frame=t)
    settings.LeftArm.keyframe_insert("gain", frame=t)
    settings.RightForeArm.keyframe_insert("mode", frame=t // 2)
    animated = timed(lambda: balance.reblend_object(arm, force=True), args.repeat)
    print(line(f"Re-blend button with {len(balance.animated_paths(arm))} animated settings", animated))
    for label, (times, _) in (("one-joint slider move", joint), ("strength slider move", strength),
                              ("one-joint slider move in the UI", joint_ui),
                              ("strength slider move in the UI", strength_ui)):
        best = min(times)
        print(f"target <= 10 ms (wall), {label}: {'met' if best <= 0.010 else 'NOT met'} "
              f"(best {best * 1000:.1f} ms, median {statistics.median(times) * 1000:.1f} ms)")


if __name__ == "__main__":
    main()
