"""Build the motion dataset: every Bandai Namco clip through the scene reader into cached arrays.

``python -m r2et_blender.dataset.build [--shared DIR] [--cache DIR] [--limit N] [--jobs 2]``

Per clip (cached under ``CACHE/dataset/clips/``, keyed by the clip's bytes, the builder version
and the skeleton template, so a change rebuilds only what it must): canonical local rotations
with the root relative to the facing frame (T, 22, 4), root motion v = (vx, vy, vz, ω_y) in the
facing frame (metres/frame, radians/frame), the performer's T-pose offsets, at 30 fps.
Per split (``CACHE/dataset/<split>.npz``): the clips concatenated, plus training windows
(60 frames, stride 30, plus one ending on each clip's last frame) and evaluation windows (120 frames, non-overlapping) as start indices.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..paths import CHARACTERS_DIR
from . import bandai

BUILD_VERSION = "4"
FPS = 30.0
TRAIN_WINDOW, TRAIN_STRIDE = 60, 30
EVAL_WINDOW = 120


def windows(lengths: np.ndarray, size: int, stride: int, cover_end: bool = False) -> np.ndarray:
    """Start indices (into the concatenated frames) of windows that stay inside one clip.

    Clips shorter than ``size`` give none. With ``cover_end`` a last window ending on the clip's
    last frame is added when the stride leaves frames out (training windows overlap anyway).
    """
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    out = []
    for s, n in zip(starts, lengths):
        if n < size:
            continue
        w = np.arange(0, n - size + 1, stride)
        if cover_end and w[-1] != n - size:
            w = np.append(w, n - size)
        out.append(s + w)
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, dtype=np.int64)


def _digest(*parts: bytes) -> str:
    h = hashlib.sha1()
    for p in parts:
        h.update(p)
    return h.hexdigest()[:16]


# --- worker side (runs in forked processes that share the imported bpy) --------------------------
_TEMPLATE = None  # Rig of the template clip, set before forking


def _signature(arm) -> tuple[str, np.ndarray]:
    """Skeleton signature: bone names and parents, and bone offsets (armature units) — but not
    the place of the root's children (BVH files put the clip's start position there). Rest
    orientations may differ (the importer orients leaf and root bones per file):
    :func:`rig.rebind` handles them."""
    from ..blender import scene_reader

    names, offsets = [], []
    for b in scene_reader.ordered_bones(arm):
        top = b.parent is None or b.parent.parent is None
        names.append(f"{b.name}|{b.parent.name if b.parent else ''}")
        offsets.append(np.zeros(3) if top else np.array(b.head_local) - np.array(b.parent.head_local))
    return "\n".join(names), np.array(offsets)


def _same_skeleton(a: tuple[str, np.ndarray], b: tuple[str, np.ndarray]) -> bool:
    """Same bones, and offsets equal within 0.5 % of the skeleton's size (capture noise)."""
    if a[0] != b[0]:
        return False
    size = max(float(np.linalg.norm(a[1], axis=1).sum()), 1e-9)
    return bool(np.abs(a[1] - b[1]).max() <= 0.005 * size)


def read_clip(path: Path, template=None):
    """Import one BVH into an empty scene and read it as a Motion (scene-reader path)."""
    import bpy

    from ..blender import file_io, scene_reader

    bpy.ops.wm.read_homefile(use_empty=True)
    arm = file_io.pick_armature(file_io.import_file(path), role="source", path=path)
    rig = None
    if template is not None and _same_skeleton(_signature(arm), template[0]):
        from ..core.rig import rebind

        bones = [arm.data.bones[n] for n in template[1].bone_names]
        rest = np.array([[list(r) for r in b.matrix_local] for b in bones], dtype=np.float64)
        rig = rebind(template[1], rest, scene_reader.world_from_armature(arm), name=arm.name)
    motion, rig = scene_reader.read_motion(arm, rig=rig, fps=FPS, extras=False)
    return motion, rig, arm


def _process(task: tuple[str, str]) -> tuple[str, int, str]:
    from ..core import root_motion

    path, out = Path(task[0]), Path(task[1])
    try:
        motion, _, _ = read_clip(path, _TEMPLATE)
        fm = root_motion.to_facing(motion.rotations, motion.root_positions, motion.offsets)
        tmp = out.with_suffix(".tmp.npz")
        np.savez(tmp, rotations=fm.rotations.astype(np.float32), velocity=fm.velocity.astype(np.float32),
                 offsets=motion.offsets.astype(np.float32), start_position=fm.start_position,
                 start_yaw=fm.start_yaw, fps=FPS)
        tmp.replace(out)
        return path.name, motion.num_frames, ""
    except Exception as exc:  # reported, the build goes on
        return path.name, 0, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


# --- driver ---------------------------------------------------------------------------------------
@dataclass
class SplitCounts:
    split: str
    clips: int
    frames: int
    train_windows: int
    eval_windows: int

    def line(self) -> str:
        return (f"{self.split}: {self.clips} clips, {self.frames} frames, "
                f"{self.train_windows} training windows ({TRAIN_WINDOW} frames), "
                f"{self.eval_windows} evaluation windows ({EVAL_WINDOW} frames)")


def build(shared: Path, cache: Path, *, limit: int | None = None, jobs: int = 2,
          progress: bool = True, splits=("train", "val")) -> dict[str, SplitCounts]:
    global _TEMPLATE
    import bpy  # noqa: F401  (imported before forking so the workers share it)

    from tqdm import tqdm

    all_clips = bandai.clips(shared, cache, splits, limit)
    template_path = next((c.path for c in all_clips if c.path.name == bandai.TEMPLATE_CLIP), None)
    if template_path is None:  # a subset without the template: take it from the training archive
        template_path = bandai.unpack_member(shared, cache, "train", bandai.TEMPLATE_CLIP)
    _, rig, arm = read_clip(template_path)
    _TEMPLATE = (_signature(arm), rig)
    template_key = _digest(_TEMPLATE[0][0].encode(), _TEMPLATE[0][1].round(3).tobytes(), rig.alignment.round(6).tobytes())
    clip_dir = Path(cache) / "dataset" / "clips"
    clip_dir.mkdir(parents=True, exist_ok=True)
    targets = {}
    for c in all_clips:
        key = _digest(c.path.read_bytes(), BUILD_VERSION.encode(), template_key.encode())
        targets[c] = clip_dir / f"{c.name}.{key}.npz"
    todo = [(str(c.path), str(t)) for c, t in targets.items() if not t.exists()]
    failed = []
    t0 = time.perf_counter()
    if todo:
        bar = tqdm(total=len(todo), unit="clip", desc="reading clips", disable=not progress, file=sys.stderr)
        if jobs > 1:
            with multiprocessing.get_context("fork").Pool(jobs) as pool:
                for name, _, err in pool.imap_unordered(_process, todo, chunksize=4):
                    if err:
                        failed.append((name, err))
                    bar.update(1)
        else:
            for task in todo:
                name, _, err = _process(task)
                if err:
                    failed.append((name, err))
                bar.update(1)
        bar.close()
    for name, err in failed:
        print(f"skipped {name}: {err}", file=sys.stderr)
    counts = {}
    for split in splits:
        counts[split] = _assemble(split, [(c, targets[c]) for c in all_clips if c.split == split and targets[c].exists()],
                                  Path(cache) / "dataset")
    if progress:
        print(f"built {len(todo) - len(failed)} clips, {len(all_clips) - len(todo)} cached, "
              f"{len(failed)} failed in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return counts


def _assemble(split: str, items: list, out_dir: Path) -> SplitCounts:
    rots, vels, lengths, names, offsets = [], [], [], [], []
    for clip, path in items:
        with np.load(path) as z:
            rots.append(z["rotations"])
            vels.append(z["velocity"])
            offsets.append(z["offsets"])
        lengths.append(len(rots[-1]))
        names.append(clip.name)
    lengths = np.array(lengths, dtype=np.int64)
    train_w = windows(lengths, TRAIN_WINDOW, TRAIN_STRIDE, cover_end=True)
    eval_w = windows(lengths, EVAL_WINDOW, EVAL_WINDOW)
    empty = np.zeros((0, 22, 4), np.float32)
    np.savez(out_dir / f"{split}.npz",
             rotations=np.concatenate(rots) if rots else empty,
             velocity=np.concatenate(vels) if vels else np.zeros((0, 4), np.float32),
             offsets=np.stack(offsets) if offsets else np.zeros((0, 22, 3), np.float32),
             clip_lengths=lengths, clip_names=np.array(names), train_windows=train_w,
             eval_windows=eval_w, fps=FPS)
    counts = SplitCounts(split, len(names), int(lengths.sum()), len(train_w), len(eval_w))
    (out_dir / f"{split}.json").write_text(json.dumps(counts.__dict__, indent=1))
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=bandai.default_shared())
    ap.add_argument("--cache", type=Path, default=bandai.default_cache())
    ap.add_argument("--limit", type=int, default=None, help="first N clips per split (for a quick subset)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--split", choices=("train", "val"), action="append", help="only these splits")
    ap.add_argument("--characters", type=Path, default=CHARACTERS_DIR,
                    help="folder of character files (.glb + .json card) for the per-character tensors")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    counts = build(args.shared, args.cache, limit=args.limit, jobs=args.jobs, progress=not args.quiet,
                   splits=tuple(args.split or ("train", "val")))
    for c in counts.values():
        print(c.line())
    from .characters import build_characters

    files = sorted(Path(args.characters).glob("*.glb"))
    tensors = build_characters(files, args.cache, progress=not args.quiet)
    by_split: dict[str, int] = {}
    for t in tensors:
        by_split[t.split or "-"] = by_split.get(t.split or "-", 0) + 1
    print("characters: " + ", ".join(f"{n} {k}" for k, n in sorted(by_split.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
