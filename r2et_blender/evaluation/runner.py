"""Benchmark runner: for each motion window and ordered character pair (A, B), A performs the
motion (Copy onto A), then each method retargets A's performance onto B; the measures of
:mod:`r2et_blender.core.metrics` are pooled per method, per pair and per split
(seen/unseen character × seen/unseen motion).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core import harm_metrics, kinematics, metrics
from ..core import methods as methods_mod
from ..core.methods import Copy
from ..core.types import Character, Motion
from . import self_contact as self_contact_mod

WINDOW = 120
PERFORMERS = ("mesh", "skeleton")
"""What the methods are given of the performer A: its body (``mesh``) or only its skeleton
(``skeleton``: like a BVH source, a performer without a body); the measures use A's body in both."""


@dataclass
class BenchCharacter:
    name: str
    split: str                      # "seen" / "unseen" / "" (user files)
    character: Character
    geo: metrics.BodyGeometry
    file: Path | None = None


@dataclass
class BenchMotion:
    name: str
    split: str
    motion: Motion


def register_tool_methods() -> None:
    """Register the benchmark's own baseline ``optim`` (per-clip optimisation,
    :mod:`..training.optim`, needs torch) in the method registry; the add-on never offers it."""
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        return

    def optim():
        from ..training.optim import OptimRetarget

        return OptimRetarget()

    methods_mod.register_method("optim", optim)


def bench_character(ch: Character, split: str = "", file: Path | None = None) -> BenchCharacter:
    if not ch.has_mesh:
        raise ValueError(f"character '{ch.name}' has no skinned mesh: the benchmark needs one")
    return BenchCharacter(ch.name, split, ch, metrics.BodyGeometry.of(ch.vertices, ch.faces, ch.weights, ch.offsets), file)


def windows_of(motion: Motion, size: int = WINDOW) -> list[Motion]:
    """Non-overlapping windows of ``size`` frames (a shorter motion is one window)."""
    t = motion.num_frames
    starts = list(range(0, t - size + 1, size)) or [0]
    out = []
    for s in starts:
        e = min(s + size, t)
        name = motion.name if len(starts) == 1 else f"{motion.name}@{s}"
        out.append(Motion(name=name, rotations=motion.rotations[s:e],
                          root_positions=motion.root_positions[s:e], fps=motion.fps, offsets=motion.offsets))
    return out


def _split_key(b: BenchCharacter, m: BenchMotion) -> str:
    return f"{b.split or 'any'} character / {m.split or 'any'} motion"


def action_group(motion_name: str) -> str | None:
    """The action of a Bandai Namco clip name (``dataset-1_raise-up-both-hands_feminine_016@40``
    → ``raise-up-both-hands``), None for other names: the benchmark reports each action apart."""
    parts = motion_name.split("@", 1)[0].split("_")
    if len(parts) < 4 or not parts[0].startswith("dataset-") or not parts[-1].isdigit():
        return None
    return "_".join(parts[1:-2])


@dataclass
class _Acc:
    """Running sums of one method on one group."""

    frames: int = 0
    mesh_frames: int = 0
    inside: dict = field(default_factory=dict)
    counted: dict = field(default_factory=dict)
    contact: list = field(default_factory=list)
    semantic: float = 0.0
    mse: float = 0.0
    local_mse: float = 0.0
    jitter: float = 0.0
    jitter_copy: float = 0.0
    skate: float = 0.0
    seconds: float = 0.0
    windows: int = 0
    torso_deg: list = field(default_factory=list)
    below_floor: float = 0.0
    below_floor_copy: float = 0.0
    skate_copy: float = 0.0
    self_contact: self_contact_mod.ContactAcc = field(default_factory=self_contact_mod.ContactAcc)

    def add(self, *, frames, mesh, sem, mse, lmse, jit, jit_copy, skate, seconds, contact, torso_deg=None,
            below_floor=0.0, below_floor_copy=0.0, skate_copy=0.0, self_contacts=None):
        self.frames += frames
        if self_contacts is not None:
            self.self_contact.add(self_contacts)
        self.windows += 1
        n = len(next(iter(mesh.inside.values())))
        self.mesh_frames += n
        for k, v in mesh.inside.items():
            self.inside[k] = self.inside.get(k, 0.0) + float(v.sum())
            self.counted[k] = self.counted.get(k, 0) + mesh.counted[k] * n
        self.contact.extend(contact)
        self.semantic += sem * frames
        self.mse += mse * frames
        self.local_mse += lmse * frames
        self.jitter += jit * frames
        self.jitter_copy += jit_copy * frames
        self.skate += skate * frames
        self.seconds += seconds
        if torso_deg is not None:
            self.torso_deg.extend(np.asarray(torso_deg, dtype=np.float64).tolist())
        self.below_floor += below_floor * frames
        self.below_floor_copy += below_floor_copy * frames
        self.skate_copy += skate_copy * frames

    def summary(self) -> dict:
        f = max(self.frames, 1)
        total_in = sum(self.inside.values())
        total_n = max(sum(self.counted.values()), 1)
        c = np.array(self.contact, dtype=np.float64)
        return {
            "penetration_pct": 100.0 * total_in / total_n,
            "penetration_by_limb_pct": {k: 100.0 * self.inside[k] / max(self.counted[k], 1) for k in self.inside},
            "contact_cm": float(c.mean()) if len(c) else None,
            "contact_kept_pct": float(100.0 * (c <= metrics.CONTACT_CM).mean()) if len(c) else None,
            "contact_samples": int(len(c)),
            "semantic_x1000": self.semantic / f,
            "mse": self.mse / f,
            "local_mse": self.local_mse / f,
            "jitter": self.jitter / f,
            "jitter_vs_copy": (self.jitter / self.jitter_copy) if self.jitter_copy > 0 else None,
            "foot_skate_cm_per_frame": self.skate / f,
            "foot_skate_copy_cm_per_frame": self.skate_copy / f,
            "torso_change_median_deg": float(np.median(self.torso_deg)) if self.torso_deg else None,
            "below_floor_cm": self.below_floor / f,
            "below_floor_copy_cm": self.below_floor_copy / f,
            "fps": self.frames / self.seconds if self.seconds > 0 else None,
            "seconds": self.seconds,
            "frames": self.frames,
            "mesh_frames": self.mesh_frames,
            "windows": self.windows,
            "self_contact": self.self_contact.summary(),
        }


def evaluate(motions: list[BenchMotion], characters: list[BenchCharacter], method_names: list[str], *,
             pairs: list[tuple[str, str]] | None = None, frame_step: int = 2, max_windows: int | None = None,
             pairs_per_window: int | None = None, progress: bool = True, extra_methods: dict | None = None,
             trace: bool = True, performer: str = "mesh") -> dict:
    """Run the benchmark; returns a JSON-ready dict (written by :func:`write_json`).

    ``performer``: one of :data:`PERFORMERS`, what the methods see of the performer.

    ``pairs_per_window``: evaluate each window on N of the pairs only, cycling through the pairs
    from window to window (every pair is still covered, on different motions), instead of all.
    """
    from tqdm import tqdm

    from ..core import self_contacts
    from ..r2et.inference import contact_geometry

    if performer not in PERFORMERS:
        raise ValueError(f"performer '{performer}': use one of {', '.join(PERFORMERS)}")
    by_name = {c.name: c for c in characters}
    if pairs is None:
        pairs = [(a.name, b.name) for a in characters for b in characters if a.name != b.name]
    for a, b in pairs:
        if a not in by_name or b not in by_name:
            raise ValueError(f"pair ({a}, {b}) names a character that is not loaded")
    extra_methods = dict(extra_methods or {})
    methods = {m: (extra_methods[m] if m in extra_methods else methods_mod.get_method(m)) for m in method_names}
    wins = [(bm, w) for bm in motions for w in windows_of(bm.motion)]
    if max_windows is not None and len(wins) > max_windows:
        pick = np.linspace(0, len(wins) - 1, max_windows).round().astype(int)
        wins = [wins[i] for i in sorted(set(pick))]
    acc: dict[str, dict[str, _Acc]] = {m: {} for m in methods}
    traces = {}
    copy = Copy()
    per = len(pairs) if not pairs_per_window else min(pairs_per_window, len(pairs))
    bar = tqdm(total=len(wins) * per, unit="window·pair", desc="benchmark", disable=not progress)
    for w_index, (bm, win) in enumerate(wins):
        performances = {}  # A's performance and its contacts depend on the window and A only
        chosen = [pairs[(w_index * per + k) % len(pairs)] for k in range(per)]
        for a_name, b_name in chosen:
            A, B = by_name[a_name], by_name[b_name]
            frames = np.arange(0, win.num_frames, frame_step)
            if a_name not in performances:
                perf = copy.retarget(win, A.character)
                perf_motion = Motion(name=win.name, rotations=perf.rotations, root_positions=perf.root_positions,
                                     fps=win.fps, offsets=A.character.offsets, source=A.character)
                given = perf_motion if performer == "mesh" else replace(perf_motion, source=Character(
                    name=A.name, offsets=A.character.offsets, present=A.character.present))
                posed_a, pos_a = metrics.pose_mesh(A.geo, perf_motion.rotations, perf_motion.root_positions,
                                                   A.character.offsets)
                mesh_a = metrics.mesh_measures(A.geo, posed_a, frames)
                geo_a = contact_geometry(A.character)
                performances[a_name] = (perf_motion, given, pos_a,
                                        {k: v <= metrics.CONTACT_CM for k, v in mesh_a.hand_distance.items()},
                                        geo_a, self_contacts.find(geo_a, perf_motion.rotations))
            perf_motion, given, pos_a, touching, geo_a, found = performances[a_name]
            geo_b = contact_geometry(B.character)
            ref = copy.retarget(perf_motion, B.character)
            pos_ref = kinematics.forward_kinematics(ref.rotations, B.character.offsets, root_position=ref.root_positions)[1]
            h = B.character.height
            jit_copy = metrics.jitter(pos_ref, h)
            floor = float(B.geo.vertices[:, 1].min())
            below_copy = float(harm_metrics.below_floor_cm(
                metrics.pose_mesh(B.geo, ref.rotations[frames], ref.root_positions[frames], B.character.offsets)[0],
                floor).mean())
            skate_copy = metrics.foot_skate(pos_ref)
            groups = ["all", _split_key(B, bm), f"pair {a_name} → {b_name}"]
            if action_group(bm.name):
                groups.append(f"action {action_group(bm.name)}")
            for name, method in methods.items():
                t0 = time.perf_counter()
                res = method.retarget(given, B.character)
                dt = time.perf_counter() - t0
                posed_b, pos_b = metrics.pose_mesh(B.geo, res.rotations, res.root_positions, B.character.offsets)
                mesh_b = metrics.mesh_measures(B.geo, posed_b, frames, hands_at=touching)
                contact = [mesh_b.hand_distance[k][i] for k in touching for i in np.flatnonzero(touching[k])]
                values = dict(
                    frames=res.num_frames, mesh=mesh_b, sem=metrics.semantic_error(pos_a, pos_b),
                    mse=metrics.mse(pos_b, pos_ref, h), lmse=metrics.mse(pos_b, pos_ref, h, local=True),
                    jit=metrics.jitter(pos_b, h), jit_copy=jit_copy, skate=metrics.foot_skate(pos_b),
                    seconds=dt, contact=contact, torso_deg=harm_metrics.torso_change_deg(res.rotations, ref.rotations),
                    below_floor=float(harm_metrics.below_floor_cm(posed_b[frames], floor).mean()),
                    below_floor_copy=below_copy, skate_copy=skate_copy,
                    self_contacts=self_contact_mod.measure(geo_a, perf_motion.rotations, geo_b, res.rotations, found),
                )
                for g in groups:
                    acc[name].setdefault(g, _Acc()).add(**values)
                if trace and not traces.get(name):
                    traces[name] = {"window": win.name, "pair": [a_name, b_name],
                                    "left_hand_height_m": pos_b[:, 17, 1].tolist(),
                                    "source_left_hand_height_m": pos_a[:, 17, 1].tolist(),
                                    "contact_frames": [int(f) for f in frames[touching["left"]]]}
            bar.update(1)
    bar.close()
    return {
        "methods": {m: {g: a.summary() for g, a in groups.items()} for m, groups in acc.items()},
        "characters": {c.name: {"split": c.split, "height_m": c.character.height,
                                "file": str(c.file) if c.file else None} for c in characters},
        "motions": [{"name": m.name, "split": m.split, "frames": m.motion.num_frames} for m in motions],
        "pairs": [list(p) for p in pairs],
        "windows": len(wins),
        "pairs_per_window": per,
        "frame_step": frame_step,
        "performer": performer,
        "traces": traces,
    }


def write_json(results: dict, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    path.write_text(json.dumps(results, indent=1))
    return path
