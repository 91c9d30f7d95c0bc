"""The two-stage R²ET trainer (reference §3).

Stage 1 trains the skeleton-aware module ΔF_s with the discriminator:
``L = 2·L_adv + L_rec + 10·L_rot + 100·L_sem`` on the semantic result q^γ; the discriminator
(vanilla GAN, real = A's performance, fake = the retarget on B) is stepped only when some fake
score exceeds 0.3.

Stage 2 starts from the stage-1 weights with ΔF_s and the discriminator frozen (no gradients,
eval mode: no dropout in ΔF_s, no batch-norm statistics update, so both stay bit-identical) and
trains the shape-aware MLPs and the gate on ``L_ret = 2·L_adv + L_cons + 10·L_rot + 0.005·L_reg``
plus the routed repulsive and attractive terms (:func:`.losses.shape_terms`).

Output folder (``--out``): ``config.json`` (the :class:`TrainConfig`), ``checkpoint.pt`` (latest
epoch: model, discriminator, optimisers, schedulers, RNG states, progress; written atomically,
with ``checkpoint.json`` beside it), ``stage1.pt`` (the end of stage 1), ``losses.csv`` (one row
per step), ``curves.png`` (updated every epoch), and at the end ``final.pt`` (model file,
:func:`r2et_blender.r2et.model_io.save_model`) and ``final.npz``
(:func:`~r2et_blender.r2et.model_io.export_numpy`).

Reproducibility: the initial weights come from ``torch.manual_seed(seed)``; each epoch reseeds
torch and builds its numpy Generator from ``(seed, stage, epoch)``, so the batches, vertex
samples, dropout masks and gate replacements of an epoch do not depend on what ran before it.
``resume`` restarts after the last completed epoch and gives the same weights as an
uninterrupted run.
"""
from __future__ import annotations

import csv
import datetime
import json
import os
import subprocess
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from ..core import contact_features
from ..core.errors import R2ETError
from ..paths import REPO_ROOT
from ..r2et.torch_model import R2ET, blend
from ..r2et.torch_networks import Normalization
from .discriminator import Discriminator
from . import losses as L
from ..core.skeleton import LIMB_NAMES
from .config import TIME_BUDGET_MINUTES, TrainConfig, estimate_seconds
from .data import BatchSampler, MotionData, TrainCharacter
from .distributed import OneProcess

__all__ = ["Trainer", "compute_normalization", "CHECKPOINT_FORMAT", "LOG_COLUMNS", "DATA_LICENCE"]

CHECKPOINT_FORMAT = "r2et-blender-train-checkpoint"
CHECKPOINT_VERSION = 1
LOG_COLUMNS = ("step", "epoch", "stage", "total", "adv", "rec", "rot", "sem", "cons", "reg", "smooth",
               *(f"R_{limb}" for limb in LIMB_NAMES), "attract", "contact_frac", "d_loss", "d_real", "d_fake",
               "d_stepped", "lr", "step_seconds", "seconds")
DATA_LICENCE = ("Trained on the Bandai Namco Research Motion Dataset (© 2022 Bandai Namco Research Inc., "
                "CC BY-NC 4.0): the weights are a derivative of that data and are for non-commercial use "
                "only. Training characters: r2et-blender's bundled anny bodies (CC0-1.0).")


def compute_normalization(motions: MotionData, characters: Sequence[TrainCharacter]) -> Normalization:
    """Statistics of the training data: quaternion mean/std over all training frames, offsets
    over the training characters, mean φ of the training characters."""
    offsets = torch.stack([c.offsets for c in characters]).numpy()
    phis = torch.stack([c.phi for c in characters]).numpy()
    # Chunked float64 moments over the frames (the data is large); same rule as from_data.
    q = motions.rotations
    n = len(q)
    s1 = np.zeros((22, 4))
    s2 = np.zeros((22, 4))
    for start in range(0, n, 65536):
        x = q[start:start + 65536].astype(np.float64)
        x = np.where(x[..., :1] < 0, -x, x)
        s1 += x.sum(0)
        s2 += (x * x).sum(0)
    mean = s1 / n
    std = np.sqrt(np.maximum(s2 / n - mean ** 2, 0.0))
    std = np.where(std < 1e-3, 1.0, std)
    ref = Normalization.from_data(q[:1], offsets, phis)  # offset / φ statistics
    return Normalization(mean, std, ref.offset_mean, ref.offset_std, ref.phi_mean)


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] % (2 ** 63))


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Trainer:
    """Runs the stages; see the module docstring.

    ``characters``: :class:`TrainCharacter` s or ``CharacterTensors`` (converted). ``data_info``:
    JSON-able description of the data for the model card (clip counts, cache path, ...).
    ``workers``: this process's place among torchrun's (:mod:`.distributed`; default one
    process); only rank 0 logs and writes files.
    """

    def __init__(self, config: TrainConfig, out_dir, motions: MotionData, characters, *,
                 progress: bool = True, log: Callable[[str], None] | None = None, data_info: dict | None = None,
                 workers: OneProcess | None = None):
        config.validate()
        self.config = config
        self.out = Path(out_dir)
        self.motions = motions
        self.characters = [c if isinstance(c, TrainCharacter) else TrainCharacter(c) for c in characters]
        self.workers = workers or OneProcess()
        for st in (1, 2):
            self.workers.check_batch(config.stage(st).batch_size)
        self.progress = progress and self.workers.is_main
        self.log = (log or (lambda s: print(s, flush=True))) if self.workers.is_main else (lambda s: None)
        self.data_info = dict(data_info or {})
        if motions.window != config.window:
            raise R2ETError(f"motion windows have {motions.window} frames, the config {config.window}")
        self.sampler = BatchSampler(motions, self.characters, config.same_character_prob, config.vertex_samples)
        torch.manual_seed(config.seed)
        mc = config.model_config()
        self.model = R2ET(mc)
        self._ddp = None  # the model's DistributedDataParallel wrapper while a stage trains on workers
        self.disc = Discriminator(mc)
        self.global_step = 0
        self.elapsed = 0.0
        self.stage_seconds: dict[str, float] = {}
        self.stages_done: list[int] = []
        self.rows: list[dict] = []
        self.normalized = False
        self.contact_geometries = None
        if mc.contact_features:
            from .contact import TorchContactGeometry

            self.contact_geometries = [
                TorchContactGeometry(contact_features.geometry(c.offsets.double().numpy(), c.vertices.double().numpy(),
                                                               c.weights.double().numpy()))
                for c in self.characters]

    @property
    def net(self):
        """What the steps call: the model, or its DistributedDataParallel wrapper while a stage
        trains on several workers."""
        return self.model if self._ddp is None else self._ddp

    # ------------------------------------------------------------------ files
    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    def _state(self, stage: int, epoch: int, opt, sched, opt_d=None, sched_d=None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "stage": stage, "epoch": epoch, "global_step": self.global_step,
            "stages_done": list(self.stages_done), "elapsed": self.elapsed,
            "stage_seconds": dict(self.stage_seconds),
            "model": self.model.state_dict(), "disc": self.disc.state_dict(),
            "normalization": self.model.normalization.stats(),
            "opt": None if opt is None else opt.state_dict(),
            "sched": None if sched is None else sched.state_dict(),
            "opt_d": None if opt_d is None else opt_d.state_dict(),
            "sched_d": None if sched_d is None else sched_d.state_dict(),
            "rng_torch": torch.get_rng_state(),
        }

    def _write_checkpoint(self, state: dict, path: Path | None = None) -> None:
        if not self.workers.is_main:
            return
        path = path or self.checkpoint_path
        _atomic_save(state, path)
        info = {k: state[k] for k in ("stage", "epoch", "global_step", "stages_done", "elapsed", "stage_seconds")}
        info["config"] = state["config"]
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(info, indent=1))
        os.replace(tmp, path.with_suffix(".json"))

    @staticmethod
    def read_checkpoint(path) -> dict:
        path = Path(path)
        if not path.is_file():
            raise R2ETError(f"no training checkpoint at {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001
            raise R2ETError(f"{path} is not a readable training checkpoint: {str(exc).splitlines()[0][:120]}") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise R2ETError(f"{path} is not an r2et-blender training checkpoint")
        if state.get("version") != CHECKPOINT_VERSION:
            raise R2ETError(f"{path} has checkpoint version {state.get('version')!r}, expected {CHECKPOINT_VERSION}")
        return state

    def _load_weights(self, state: dict, stage1_only: bool = False) -> None:
        """Weights of a checkpoint. ``stage1_only`` (a stage-1 checkpoint that starts stage 2):
        ΔF_g and F_w keep their fresh initialisation where the checkpoint's differ in shape (a
        stage 1 trained without the contact features; stage 1 never trains them)."""
        norm = Normalization.from_stats(state["normalization"])
        weights = dict(state["model"])
        fresh = False
        if stage1_only:
            mine = self.model.state_dict()
            for key in list(weights):
                if key.startswith(("shape_module.", "gate.")) and key in mine and mine[key].shape != weights[key].shape:
                    del weights[key]
                    fresh = True
            if fresh:  # drop all of ΔF_g and F_w, not a mix
                for key in [k for k in weights if k.startswith(("shape_module.", "gate."))]:
                    del weights[key]
        self.model.set_normalization(norm, reset_shape_identity=fresh)
        missing, unexpected = self.model.load_state_dict(weights, strict=not fresh)
        if fresh and (unexpected or any(not k.startswith(("shape_module.", "gate.")) for k in missing)):
            raise R2ETError(f"stage-1 checkpoint does not match the model: missing {missing}, unexpected {unexpected}")
        self.disc.load_state_dict(state["disc"])
        self.normalized = True

    # ------------------------------------------------------------------ log
    def _log_path(self) -> Path:
        return self.out / "losses.csv"

    def _restore_log(self) -> None:
        path = self._log_path()
        self.rows = []
        if path.is_file():
            with open(path, newline="") as fh:
                for row in csv.DictReader(fh):
                    if int(row["step"]) <= self.global_step:
                        self.rows.append(row)
        self._rewrite_log()

    def _rewrite_log(self) -> None:
        if not self.workers.is_main:
            return
        path = self._log_path()
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=LOG_COLUMNS, extrasaction="ignore")
            w.writeheader()
            for row in self.rows:
                w.writerow(row)
        os.replace(tmp, path)

    def _append_log(self, rows: list[dict]) -> None:
        if not self.workers.is_main:
            return
        path = self._log_path()
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=LOG_COLUMNS, extrasaction="ignore")
            if new:
                w.writeheader()
            for row in rows:
                w.writerow(row)

    def plot(self) -> Path | None:
        """Plot the loss curves to ``curves.png`` (matplotlib Agg)."""
        if not self.rows or not self.workers.is_main:
            return None
        from .plots import plot_curves

        return plot_curves(self.rows, self.out / "curves.png")

    # ------------------------------------------------------------------ run
    def run(self, stages: Sequence[int] = (1, 2), resume: bool = False, init: str | Path | None = None) -> Path | None:
        """Train the given stages; returns the path of ``final.pt`` (None if nothing ran)."""
        cfg = self.config
        torch.set_num_threads(int(cfg.threads))
        self.out.mkdir(parents=True, exist_ok=True)
        state = None
        if resume and self.checkpoint_path.is_file():
            state = self.read_checkpoint(self.checkpoint_path)
            saved = TrainConfig.from_dict(state["config"]).to_dict()
            mine = cfg.to_dict()
            saved.pop("threads"), mine.pop("threads")
            if saved != mine:
                raise R2ETError(f"--resume: {self.checkpoint_path} was made with another config; "
                                "resume with the same preset and settings (see config.json)")
            self._load_weights(state)
            self.global_step = int(state["global_step"])
            self.elapsed = float(state["elapsed"])
            self.stage_seconds = dict(state.get("stage_seconds", {}))
            self.stages_done = list(state["stages_done"])
            self._restore_log()
            self.log(f"resuming {self.checkpoint_path}: stage {state['stage']}, {state['epoch']} epoch(s) done, "
                     f"step {self.global_step}")
        elif self.checkpoint_path.is_file() and not resume:
            raise R2ETError(f"{self.checkpoint_path} exists: pass --resume to continue it, or choose another --out")
        elif resume:
            self.log(f"--resume: no checkpoint in {self.out}; starting afresh")
        self.workers.barrier()  # every rank has seen the run folder as it was
        if state is None:
            if self._log_path().exists() and self.workers.is_main:
                self._log_path().unlink()
            if 1 not in stages:
                src = Path(init) if init else self.out / "stage1.pt"
                s1 = self.read_checkpoint(src)
                if 1 not in s1["stages_done"]:
                    raise R2ETError(f"{src} holds no finished stage 1")
                self._load_weights(s1, stage1_only=True)
                self.stages_done = [1]
                self.global_step = int(s1["global_step"])
                self.elapsed = float(s1["elapsed"])
                self.stage_seconds = dict(s1.get("stage_seconds", {}))
        if self.workers.is_main:
            cfg.save(self.out / "config.json")
        self._print_estimate(stages)
        ran = False
        for stage in stages:
            if stage in self.stages_done:
                continue
            if stage == 2 and 1 not in self.stages_done:
                raise R2ETError("stage 2 needs a finished stage 1")
            resume_state = state if (state is not None and int(state["stage"]) == stage) else None
            self._train_stage(stage, resume_state)
            ran = True
        if not ran and state is None:
            return None
        return self._finish()

    def _print_estimate(self, stages) -> None:
        cfg = self.config
        nw = self.motions.num_windows
        parts = []
        for st in stages:
            s = cfg.stage(st)
            parts.append(f"stage {st}: {s.epochs} epochs × {cfg.steps_per_epoch(st, nw)} steps (batch {s.batch_size})")
        est = {t: sum(estimate_seconds(cfg, st, nw, t) for st in stages) / 60 for t in (2, 1)}
        note = "" if cfg.model.get("name") in ("cpu", "paper") else " (other network sizes differ)"
        self.log("; ".join(parts))
        self.log(f"estimated time on the 2-core machine: {est[2]:.0f} min with 2 threads (idle machine), "
                 f"{est[1]:.0f} min with 1 thread; running with {cfg.threads}{note}")

    # ------------------------------------------------------------------ one stage
    def _setup_stage(self, stage: int):
        cfg = self.config
        s = cfg.stage(stage)
        milestones = [s.lr_decay_epoch] if s.lr_decay_epoch > 0 else []
        betas = tuple(cfg.betas)
        for p in self.model.parameters():
            p.requires_grad_(False)
        for p in self.model.stage_parameters(stage):
            p.requires_grad_(True)
        opt_d = sched_d = None
        if stage == 1:
            for p in self.disc.parameters():
                p.requires_grad_(True)
            opt_d = torch.optim.Adam(self.disc.parameters(), lr=s.lr, betas=betas)
            sched_d = torch.optim.lr_scheduler.MultiStepLR(opt_d, milestones, gamma=s.lr_decay)
        else:
            for p in self.disc.parameters():
                p.requires_grad_(False)
        opt = torch.optim.Adam(self.model.stage_parameters(stage), lr=s.lr, betas=betas)
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones, gamma=s.lr_decay)
        return opt, sched, opt_d, sched_d

    def _train_modes(self, stage: int) -> None:
        self.model.train()
        if stage == 1:
            self.disc.train()
        else:
            self.model.skeleton_module.eval()
            self.disc.eval()

    def _train_stage(self, stage: int, state: dict | None) -> None:
        cfg = self.config
        s = cfg.stage(stage)
        if stage == 1 and not self.normalized:
            self.model.set_normalization(compute_normalization(self.motions, self.characters))
            self.normalized = True
        opt, sched, opt_d, sched_d = self._setup_stage(stage)
        self._ddp = self.workers.wrap(self.model)  # after _setup_stage: DDP syncs what requires grad
        start_epoch = 0
        if state is not None:
            opt.load_state_dict(state["opt"])
            sched.load_state_dict(state["sched"])
            if opt_d is not None and state.get("opt_d") is not None:
                opt_d.load_state_dict(state["opt_d"])
                sched_d.load_state_dict(state["sched_d"])
            start_epoch = int(state["epoch"])
            torch.set_rng_state(state["rng_torch"])
        steps = cfg.steps_per_epoch(stage, self.motions.num_windows)
        key = f"stage{stage}"
        self.log(f"stage {stage}: {s.epochs} epochs × {steps} steps, batch {s.batch_size}, "
                 f"{self.motions.num_windows} windows, {len(self.characters)} characters")
        for epoch in range(start_epoch, s.epochs):
            self._train_modes(stage)
            rng = np.random.default_rng([cfg.seed, stage, epoch])
            torch.manual_seed(_seed(cfg.seed, stage, epoch, *self.workers.seed_parts))
            order = self.sampler.epoch_order(rng, steps * s.batch_size)
            rows = []
            bar = None
            if self.progress:
                from tqdm import tqdm

                bar = tqdm(total=steps, desc=f"stage {stage} epoch {epoch + 1}/{s.epochs}", unit="step",
                           dynamic_ncols=True, leave=True)
            for i in range(steps):
                t0 = time.perf_counter()
                batch = self.sampler.batch(rng, order[i * s.batch_size:(i + 1) * s.batch_size],
                                           skeleton_jitter=self.config.skeleton_jitter if stage == 1 else 0.0,
                                           posture_jitter_deg=self.config.posture_jitter_deg,
                                           skeleton_mix=self.config.skeleton_mix and stage == 1)
                batch = self.workers.shard(batch)  # this worker's share of the global batch
                if stage == 1:
                    terms = self.step_stage1(batch, opt, opt_d)
                else:
                    terms = self.step_stage2(batch, opt)
                terms = self.workers.mean(terms)
                dt = time.perf_counter() - t0
                self.elapsed += dt
                self.stage_seconds[key] = self.stage_seconds.get(key, 0.0) + dt
                self.global_step += 1
                row = {"step": self.global_step, "epoch": epoch + 1, "stage": stage, "lr": opt.param_groups[0]["lr"],
                       "step_seconds": round(dt, 4), "seconds": round(self.elapsed, 3)}
                row.update({k: float(v) for k, v in terms.items()})
                rows.append(row)
                if bar is not None:
                    bar.update(1)
                    if i % 5 == 0 or i == steps - 1:
                        bar.set_postfix(loss=f"{row['total']:.4g}", s_step=f"{dt:.2f}")
                if epoch == start_epoch and i == 9 and steps * s.epochs > 20:
                    self._report_speed(stage, rows, epoch, steps, bar)
            if bar is not None:
                bar.close()
            sched.step()
            if sched_d is not None:
                sched_d.step()
            self.rows.extend(rows)
            self._append_log(rows)
            if epoch + 1 == s.epochs:
                self.stages_done.append(stage)
            ckpt = self._state(stage, epoch + 1, opt, sched, opt_d, sched_d)
            self._write_checkpoint(ckpt)
            if epoch + 1 == s.epochs and stage == 1:
                self._write_checkpoint(ckpt, self.out / "stage1.pt")
            try:
                self.plot()
            except Exception as exc:  # noqa: BLE001 - a plot must never stop training
                self.log(f"warning: could not plot the curves: {exc}")
            mean = {k: np.mean([r[k] for r in rows]) for k in ("total",)}
            self.log(f"stage {stage} epoch {epoch + 1}/{s.epochs}: mean loss {mean['total']:.4g}, "
                     f"{self.stage_seconds[key] / 60:.1f} min in this stage")
        if s.epochs == 0 and stage not in self.stages_done:
            self.stages_done.append(stage)
            self._write_checkpoint(self._state(stage, 0, opt, sched, opt_d, sched_d))
            if stage == 1:
                self._write_checkpoint(self._state(stage, 0, opt, sched, opt_d, sched_d), self.out / "stage1.pt")

    def _report_speed(self, stage, rows, epoch, steps, bar) -> None:
        cfg = self.config
        per_step = float(np.median([r["step_seconds"] for r in rows[2:]]))
        s = cfg.stage(stage)
        left = ((s.epochs - epoch) * steps - len(rows)) * per_step
        later = 0.0
        if stage == 1 and 2 not in self.stages_done:
            # stage 2 at its nominal time, scaled by how much slower than nominal stage 1 runs
            nominal = estimate_seconds(cfg, 1, self.motions.num_windows) / max(1, s.epochs * steps)
            later = estimate_seconds(cfg, 2, self.motions.num_windows) * per_step / max(1e-9, nominal)
        msg = f"stage {stage}: {per_step:.2f} s/step measured → about {left / 60:.0f} min left in this stage"
        total = (self.elapsed + left + later) / 60
        if stage == 1:
            msg += f", about {total:.0f} min for both stages"
        if total > TIME_BUDGET_MINUTES and cfg.preset == "cpu":
            msg += (f" — over the {TIME_BUDGET_MINUTES:.0f}-minute budget: the machine looks loaded"
                    + ("; consider restarting with --threads 1" if cfg.threads > 1 else ""))
        (bar.write if bar is not None else self.log)(msg)

    # ------------------------------------------------------------------ steps
    def _forward(self, batch, contact: bool = False):
        """The model on a batch; ``contact`` (stage 2): with the contact features (the source's
        body hidden from a ``contact_source_dropout`` share of the samples)."""
        fn = None
        if contact and self.contact_geometries is not None:
            from .contact import batch_features

            known = torch.rand(batch.q_A.shape[0]) >= float(self.config.contact_source_dropout)

            def fn(q_sem):
                return batch_features(q_sem, batch.char_B, batch.q_A, batch.char_A, self.contact_geometries, known)
        return self.net(batch.q_A, batch.gamma_A, batch.gamma_B, batch.phi_A, batch.phi_B, strength=1.0,
                        contact=fn)

    def stage1_losses(self, batch, out=None) -> dict[str, torch.Tensor]:
        """Stage-1 loss terms (generator side) of a batch."""
        cfg, w = self.config, self.config.weights
        out = self._forward(batch) if out is None else out
        q = out.q_sem
        terms = {
            "rec": L.reconstruction_loss(q, batch),
            "rot": L.twist_loss(q, cfg.twist_limit_deg),
            "sem": L.semantic_loss(q, batch.gamma_B, batch.q_A, batch.gamma_A),
        }
        with torch.no_grad():
            real = L.motion_features(batch.q_A, batch.gamma_A, batch.vel_A, batch.height_A)
        fake = L.motion_features(q, batch.gamma_B, batch.vel_B, batch.height_B)
        terms["adv"] = L.generator_loss(self.disc, fake)
        terms["total"] = w.adv * terms["adv"] + w.rec * terms["rec"] + w.rot * terms["rot"] + w.sem * terms["sem"]
        if w.smooth > 0:
            terms["smooth"] = L.smoothness_loss(q, batch.q_A, batch.gamma_B, batch.height_B)
            terms["total"] = terms["total"] + w.smooth * terms["smooth"]
        terms["_real"], terms["_fake"] = real, fake
        return terms

    def step_stage1(self, batch, opt, opt_d) -> dict[str, float]:
        cfg = self.config
        terms = self.stage1_losses(batch)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        params = self.model.stage_parameters(1)
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        d_loss, real_s, fake_s = L.discriminator_loss(self.disc, terms["_real"], terms["_fake"])
        stepped = self.workers.any(bool(fake_s.max() > cfg.disc_threshold))
        opt_d.zero_grad(set_to_none=True)
        if stepped:
            d_loss.backward()
            self.workers.average(self.disc.parameters())
            torch.nn.utils.clip_grad_norm_(self.disc.parameters(), cfg.grad_clip)
            opt_d.step()
        self.workers.average(buffers=self.disc.buffers())  # its batch-norm statistics
        result = {k: float(v.detach()) for k, v in terms.items() if not k.startswith("_")}
        result.update(d_loss=float(d_loss.detach()), d_real=float(real_s.mean()), d_fake=float(fake_s.mean()),
                      d_stepped=float(stepped))
        return result

    def stage2_losses(self, batch, out=None, route: bool = True) -> dict[str, torch.Tensor]:
        """Stage-2 terms: L_ret's parts, the (routed) repulsive/attractive terms and ``total``."""
        cfg, w = self.config, self.config.weights
        out = self._forward(batch, contact=True) if out is None else out
        q = out.q
        # cfg.gate_cons False: L_cons trains the limb MLPs only (the gate's w is detached in it)
        q_cons = q if cfg.gate_cons else blend(out.q_sem.detach(), out.q_shape, out.w_used.detach(), 1.0)
        terms = {
            "cons": L.consistency_loss(q_cons, out.q_sem, batch),
            "rot": L.twist_loss(q, cfg.twist_limit_deg),
            "reg": L.gate_regularizer(out.w),
            "adv": L.generator_loss(self.disc, L.motion_features(q, batch.gamma_B, batch.vel_B, batch.height_B)),
        }
        terms["ret"] = w.adv * terms["adv"] + w.cons * terms["cons"] + w.rot * terms["rot"] + w.reg * terms["reg"]
        if w.smooth > 0:  # the jitter stage 2 adds to the frozen stage-1 result
            terms["smooth"] = L.smoothness_loss(q, out.q_sem.detach(), batch.gamma_B, batch.height_B)
            terms["ret"] = terms["ret"] + w.smooth * terms["smooth"]
        contact = L.contact_masks(batch, self.characters, cfg.contact_threshold)
        shape = L.shape_terms(out, batch, self.characters, dead_zones=cfg.dead_zones, scale=cfg.penetration_scale,
                              contact=contact, attract_truncation=cfg.attract_truncation,
                              gate_factor=w.gate_shape, route=route, attract_to_arms=cfg.attract_to_arms,
                              arm_factor=cfg.attract_arm_factor, two_sided=cfg.attract_two_sided,
                              nearest=cfg.attract_nearest)
        terms.update(shape)
        rep = sum(shape[f"R_{limb}"] for limb in LIMB_NAMES)
        terms["total"] = terms["ret"] + w.repulsive * rep + w.attractive * shape["attract"]
        terms["contact_frac"] = torch.stack([m.float().mean() for m in contact.values()]).mean()
        return terms

    def step_stage2(self, batch, opt) -> dict[str, float]:
        terms = self.stage2_losses(batch)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(self.model.stage_parameters(2), self.config.grad_clip)
        opt.step()
        return {k: float(v.detach()) for k, v in terms.items() if k != "ret"}

    # ------------------------------------------------------------------ the end
    def _finish(self) -> Path:
        from ..r2et.model_io import export_numpy, save_model

        cfg = self.config
        meta = {
            "name": f"R²ET ({cfg.preset} preset)",
            "licence": "CC BY-NC 4.0 (non-commercial use only)",
            "licence_note": DATA_LICENCE,
            "training_data": {
                "motions": "Bandai Namco Research Motion Dataset (https://github.com/BandaiNamcoResearchInc/"
                           "Bandai-Namco-Research-Motiondataset), © 2022 Bandai Namco Research Inc., CC BY-NC 4.0",
                "clips": int(len(self.motions.clip_lengths)),
                "frames": self.motions.num_frames,
                "windows": self.motions.num_windows,
                "characters": [c.name for c in self.characters],
                **self.data_info,
            },
            "train_config": cfg.to_dict(),
            "stages": list(self.stages_done),
            "steps": self.global_step,
            "training_seconds": round(self.elapsed, 1),
            "stage_seconds": {k: round(v, 1) for k, v in self.stage_seconds.items()},
            "torch_threads": int(cfg.threads),
            "torch": torch.__version__,
            "git_commit": _git_commit(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }
        self.model.eval()
        path = self.out / "final.pt"
        if self.workers.is_main:
            save_model(path, self.model, meta=meta)
            export_numpy(self.out / "final.npz", self.model)
        self.workers.barrier()
        self.log(f"wrote {path} and {self.out / 'final.npz'} ({self.elapsed / 60:.1f} min of training)")
        return path
