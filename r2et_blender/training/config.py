"""Typed training configuration (:class:`TrainConfig`), saved as JSON next to every checkpoint.

Two presets:

- ``paper``: the reference schedule (``shared/docs/r2et-reference.md`` §3) with the reference
  network sizes: stage 1 30 epochs, batch 32, lr 1e-3 ×0.1 at epoch 20; stage 2 50 epochs,
  batch 16, ×0.1 at epoch 30. An epoch is one pass over the training windows.
- ``cpu``: the CPU-sized networks (``R2ETConfig`` preset ``cpu``) and a schedule sized so that
  BOTH stages train in at most 90 minutes on the project's 2-core machine (see
  :data:`STEP_SECONDS` for the measured step times the sizing rests on). An epoch there is a
  fixed number of sampled batches (``steps_per_epoch``).

Any field can be overridden from the command line with ``--set section.field=value``
(:meth:`TrainConfig.override`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Mapping

from ..core.config_values import config_fields
from ..core.errors import R2ETError
from ..r2et.config import R2ETConfig, preset_config

__all__ = ["StageConfig", "LossWeights", "TrainConfig", "PRESETS", "train_preset", "CPU_STEP_SECONDS",
           "TIME_BUDGET_MINUTES", "STEP_SECONDS", "estimate_seconds"]

"""The four limbs of the shape-aware module, in the order of the dead zones."""


@dataclass
class StageConfig:
    """Schedule of one training stage."""

    epochs: int = 30
    steps_per_epoch: int = 0
    """Batches per epoch; 0 = one pass over the training windows (``ceil(windows / batch)``)."""
    batch_size: int = 32
    lr: float = 1e-3
    lr_decay_epoch: int = 20
    """The learning rate is multiplied by ``lr_decay`` after this many epochs (0 = never)."""
    lr_decay: float = 0.1


@dataclass
class LossWeights:
    """Loss weights (reference §3).

    Stage 1: ``2·adv + rec + 10·rot + 100·sem``. Stage 2: ``L_ret = 2·adv + cons + 10·rot +
    0.005·reg``; each limb MLP additionally gets its own repulsive term (weight ``repulsive``),
    the gate gets ``gate_shape·(Σ_ℓ R_ℓ + attractive·A)``.
    """

    adv: float = 2.0
    rec: float = 1.0
    rot: float = 10.0
    sem: float = 100.0
    cons: float = 1.0
    reg: float = 0.005
    repulsive: float = 1.0
    attractive: float = 1.0
    gate_shape: float = 0.5
    smooth: float = 0.0
    """This project's addition (0 = the reference): weight of :func:`.losses.smoothness_loss`
    (the result's joint accelerations against a reference's): in stage 1 the skeleton-aware
    output against Copy, in stage 2 the final output against the frozen stage-1 output."""


@dataclass
class TrainConfig:
    """Everything a training run depends on (besides the data)."""

    preset: str = "paper"
    model: dict = field(default_factory=lambda: R2ETConfig().to_dict())
    """:class:`R2ETConfig` as a dict (its ``window`` is kept equal to :attr:`window`)."""
    stage1: StageConfig = field(default_factory=lambda: StageConfig(30, 0, 32, 1e-3, 20))
    stage2: StageConfig = field(default_factory=lambda: StageConfig(50, 0, 16, 1e-3, 30))
    betas: tuple[float, float] = (0.5, 0.999)
    grad_clip: float = 25.0
    weights: LossWeights = field(default_factory=LossWeights)
    dead_zones: tuple[float, float, float, float] = (3.0, 6.0, 10.0, 15.0)
    """Repulsive dead zones (per-frame mean penetration × 1000 / height) for left arm, right arm,
    left leg, right leg."""
    penetration_scale: float = 1000.0
    """Repulsive and attractive terms: distance / target height × this."""
    attract_truncation: float = 0.20
    """No attractive pull from points farther than this (metres) from the body; the fields'
    own truncation applies when it is smaller."""
    attract_to_arms: bool = False
    """This project's addition (False = the reference): route each hand's attractive term to its
    arm's shape MLP too (see :func:`.losses.shape_terms`); with the reference routing only the
    gate sees the attraction, so the arm MLPs push touching hands away from the body."""
    gate_cons: bool = True
    """Stage 2: whether L_cons (the tie to the stage-1 result) also trains the gate (True = the
    reference). It pulls w towards 0 on every frame while the repulsive terms push it up only on
    the few frames above a dead zone, and a sigmoid pushed far to 0 stops learning; with False
    the gate learns from the shape terms, L_adv, L_rot and L_reg only."""
    attract_arm_factor: float = 1.0
    """With ``attract_to_arms``: the scale of the attraction's gradient in the arm MLPs (the gate
    keeps ``weights.gate_shape``)."""
    attract_two_sided: bool = False
    """The attraction also counts the hand vertices' inside distance (see
    :func:`.losses.shape_terms`); False = the reference's outside distance only."""
    attract_nearest: bool = False
    """The attraction measures each hand's nearest vertex (signed distance to the body) instead
    of the mean over its vertices (see :func:`.losses.shape_terms`); False = the reference's mean,
    which rewards burying a touching hand."""
    contact_source_dropout: float = 0.2
    """Stage 2 with the model's ``contact_features``: the share of samples whose source body the
    networks do not see (the unknown-source features), so that they also learn what to do with a
    motion that has no performer mesh (a BVH)."""
    contact_threshold: float = 0.02
    """A's hand counts as touching A's body when one of its vertices is within this distance
    (metres) of, or inside, A's body."""
    twist_limit_deg: float = 100.0
    same_character_prob: float = 0.5
    disc_threshold: float = 0.3
    """The discriminator is stepped only when some fake score exceeds this."""
    window: int = 60
    seed: int = 0
    vertex_samples: int = 96
    """Vertices sampled per limb (and per hand) per character per step."""
    skeleton_jitter: float = 0.0
    """Stage 1 only: scale the spine, arm and leg offsets of A and B by random factors
    exp(N(0, σ)) per sample (A = B pairs keep one skeleton), so that the skeleton-aware module sees
    more skeletons than the few training characters and generalises to unseen ones. 0 = off (the
    reference); stage 2 never jitters (the meshes belong to the real skeletons)."""
    skeleton_mix: bool = False
    """Stage 1 only: replace A's and B's skeletons by blends (1 − t)·γ + t·γ' with another
    training character's, t ~ U(0, 1), so the skeleton-aware module sees a continuum of realistic
    skeletons between the training characters (applied before ``skeleton_jitter``). False = the
    reference."""
    posture_jitter_deg: float = 0.0
    """Both stages: compose every non-root joint's rotation in a training window with a random
    rotation held over the window (angle |N(0, σ)| degrees, random axis), so the networks see
    postures beyond the training performers' (on the validation motions, another capture session,
    the mean shoulder and upper-arm rotations differ from the training data's by 21-25°, three
    times the training spread). 0 = off (the reference)."""
    threads: int = 2

    def __post_init__(self) -> None:
        # canonical form: every model field present, the model's window = the training window
        data = dict(self.model)
        data["window"] = int(self.window)
        self.model = R2ETConfig.from_dict(data).to_dict()
        self.betas = tuple(float(b) for b in self.betas)
        self.dead_zones = tuple(float(d) for d in self.dead_zones)

    # ------------------------------------------------------------------ derived
    def model_config(self) -> R2ETConfig:
        data = dict(self.model)
        data["window"] = int(self.window)
        return R2ETConfig.from_dict(data)

    def stage(self, stage: int) -> StageConfig:
        if stage == 1:
            return self.stage1
        if stage == 2:
            return self.stage2
        raise ValueError("stage must be 1 or 2")

    def steps_per_epoch(self, stage: int, num_windows: int) -> int:
        s = self.stage(stage)
        if s.steps_per_epoch > 0:
            return int(s.steps_per_epoch)
        return max(1, -(-int(num_windows) // int(s.batch_size)))

    def validate(self) -> None:
        self.model_config()  # raises on a bad model config
        for st in (1, 2):
            s = self.stage(st)
            if s.epochs < 0 or s.batch_size < 1 or s.steps_per_epoch < 0 or not s.lr > 0:
                raise R2ETError(f"training config: stage {st} needs epochs >= 0, batch_size >= 1,"
                                " steps_per_epoch >= 0 and lr > 0")
        if len(self.dead_zones) != 4:
            raise R2ETError("training config: dead_zones needs 4 values (left arm, right arm, left leg, right leg)")
        if not 0.0 <= self.same_character_prob <= 1.0:
            raise R2ETError("training config: same_character_prob must lie in [0, 1]")
        if self.vertex_samples < 1 or self.threads < 1 or self.window < 2:
            raise R2ETError("training config: vertex_samples, threads must be >= 1 and window >= 2")

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        def plain(x):
            if is_dataclass(x):
                return {f.name: plain(getattr(x, f.name)) for f in fields(x)}
            if isinstance(x, (list, tuple)):
                return [plain(v) for v in x]
            if isinstance(x, dict):
                return {k: plain(v) for k, v in x.items()}
            return x

        return plain(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def save(self, path) -> Path:
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.to_json())
        tmp.replace(path)
        return path

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        readers = {"stage1": lambda v: _section(StageConfig, v, "stage1"),
                   "stage2": lambda v: _section(StageConfig, v, "stage2"),
                   "weights": lambda v: _section(LossWeights, v, "weights"),
                   "model": lambda v: R2ETConfig.from_dict(v).to_dict()}
        kwargs = config_fields(cls, data, "training config", readers)
        cfg = cls(**kwargs)
        cfg.validate()
        return cfg

    @classmethod
    def load(cls, path) -> "TrainConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))

    def override(self, assignments) -> "TrainConfig":
        """A copy with ``section.field=value`` assignments applied (values parsed as JSON, else
        taken as strings), e.g. ``stage1.epochs=2``, ``model.q_width=64``, ``seed=3``."""
        data = self.to_dict()
        for item in assignments or ():
            if "=" not in item:
                raise R2ETError(f"--set expects key=value, got {item!r}")
            key, raw = item.split("=", 1)
            try:
                value = json.loads(raw)
            except json.JSONDecodeError:
                value = raw
            node = data
            parts = key.strip().split(".")
            for p in parts[:-1]:
                if not isinstance(node.get(p), dict):
                    raise R2ETError(f"--set: unknown section {p!r} in {key!r}")
                node = node[p]
            if parts[-1] not in node:
                raise R2ETError(f"--set: unknown field {key!r}")
            node[parts[-1]] = value
        return TrainConfig.from_dict(data)


def _section(cls, value: Any, what: str):
    return cls(**config_fields(cls, value, f"training config: {what}"))


STEP_SECONDS: dict[str, dict[int, dict[int, tuple[float, int]]]] = {
    # cpu with the semantic inputs (stage 1) and the contact features and pull inputs (stage 2,
    # computed per batch for targets and sources); 2026-12-19 except stage 2 with 2 threads (12-17)
    "cpu": {2: {1: (0.55, 16), 2: (1.25, 16)}, 1: {1: (0.67, 16), 2: (1.23, 16)}},
    "paper": {2: {1: (1.18, 32), 2: (0.46, 16)}, 1: {1: (1.65, 32), 2: (0.65, 16)}},
}
"""Measured seconds per training step (and the batch size measured) on the project's 2-core
machine, full data, 10 training characters: ``{network preset: {torch threads: {stage:
(seconds, batch)}}}`` (``paper`` with 1 thread: extrapolated). Two threads are fastest on an
otherwise idle machine in stage 1; stage 2 runs as fast with one (the 1-thread figures were
measured with another process on the second core). When another process keeps a core busy, two
OpenMP threads slow down about 4× while one thread stays near its idle speed, so use
``--threads 1`` on a loaded machine. Used for the estimate printed at the start."""
CPU_STEP_SECONDS = {t: {st: v[0] for st, v in d.items()} for t, d in STEP_SECONDS["cpu"].items()}

TIME_BUDGET_MINUTES = 90.0
"""The ``cpu`` preset must train both stages within this on the project's machine."""


def _paper() -> TrainConfig:
    return TrainConfig(preset="paper", model=preset_config("paper").to_dict())


def _cpu() -> TrainConfig:
    return TrainConfig(
        preset="cpu",
        model=preset_config("cpu").to_dict(),
        # 3000 + 2400 steps (see STEP_SECONDS; stage 2 computes the contact features of every batch).
        # Stage 1 had 16 epochs before ΔF_s saw the semantic inputs; with them 3 epochs already beat
        # the 16 without, and the shorter stage 1 keeps both stages within the budget.
        stage1=StageConfig(epochs=10, steps_per_epoch=300, batch_size=16, lr=1e-3, lr_decay_epoch=7),
        stage2=StageConfig(epochs=8, steps_per_epoch=300, batch_size=16, lr=1e-3, lr_decay_epoch=6),
        # With 10 training characters the skeleton-aware module memorised them: on unseen ones its
        # semantic error was worse than Copy's (4.67 vs 3.71 ×1000), on seen ones better (2.53 vs 3.28).
        # Jitter alone (σ = 0.15) taught it large corrections for large differences and made the
        # real, smaller ones worse (train characters without jitter: 0.757 vs Copy 0.620 ×1000);
        # blends of the training skeletons keep the differences realistic, a small jitter on top.
        skeleton_mix=True,
        skeleton_jitter=0.04,
        # The per-frame residuals made the output jitter (3-7× Copy's joint acceleration on unseen
        # characters); penalise the result's acceleration against Copy's (losses.smoothness_loss).
        # L_sem × 1000 instead of 100: the semantic error is what stage 1 is for, and at 100 the
        # constant adversarial term dominated the gradient (v5: −2 % on validation, −7 % on training pairs).
        weights=LossWeights(sem=1000.0, smooth=1.0),
        # The first run's shape module (gate at 1) cut penetration by 76 % but moved touching hands
        # 37 % farther from the body: let the arm MLPs see the attraction as well.
        # With the full attraction gradient the arms pulled the hands into the body (contact −56 %,
        # penetration +50 % after one epoch); 0.3 of it, and arm dead zones at 0 so that any arm
        # penetration is pushed back while the hands are pulled to the surface.
        # Later: the mean over the hand's vertices rewards burying a touching hand (it is smallest
        # with the whole hand inside); the nearest vertex's signed distance, both sides, is
        # smallest with the hand resting on the body. Arm gradient factor: at 1.0 the arm MLPs
        # barely moved (penetration −4 % after 2 epochs), at 0 (the reference) they pushed the
        # arms far out (penetration −92 %, contact error ×3.8, after 3 epochs); 0.3 in between.
        # With the contact features (model preset) the arm MLPs can tell touching hands from sinking
        # ones, and the full attraction gradient works best (8 windows × 3 pairs after 5 epochs:
        # factor 1.0 penetration −71 %, contact −53 % against Copy; factor 0.3 −84 % and −12 %).
        attract_to_arms=True,
        attract_arm_factor=1.0,
        attract_nearest=True,
        attract_two_sided=True,
        dead_zones=(0.0, 0.0, 10.0, 15.0),
        # The reference's L_cons pulled the gate to 0 on every frame and it never reopened (first run).
        gate_cons=False,
        posture_jitter_deg=12.0,
    )


PRESETS = {"paper": _paper, "cpu": _cpu}


def estimate_seconds(config: TrainConfig, stage: int, num_windows: int, threads: int | None = None) -> float:
    """Nominal training time of one stage on the project's machine, from :data:`STEP_SECONDS`
    of the network preset closest to the config's (by name; scaled linearly with the batch)."""
    table = STEP_SECONDS.get(config.model.get("name", "cpu"), STEP_SECONDS["cpu"])
    sec, batch = table.get(int(threads or config.threads), table[2])[stage]
    s = config.stage(stage)
    return sec * s.batch_size / batch * s.epochs * config.steps_per_epoch(stage, num_windows)


def train_preset(name: str) -> TrainConfig:
    """A fresh copy of a named training preset (``paper`` or ``cpu``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise R2ETError(f"unknown training preset '{name}'; available: {', '.join(PRESETS)}") from None
