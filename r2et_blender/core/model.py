"""The R²ET networks (PyTorch): skeleton-aware module ΔF_s, shape-aware module ΔF_g, balancing
gate F_w, the stage-1 discriminator, the composed :class:`R2ET` model and the retargeting method
:class:`R2ETMethod` that plugs it into :mod:`r2et_blender.core.methods`.

Everything follows ``shared/docs/r2et-reference.md`` §2. Conventions:

- Quaternions are ``(w, x, y, z)``, Hamilton product (:func:`quat_mul` matches
  :func:`r2et_blender.core.quaternion.multiply`); rotations are local, T-pose relative, on the
  22 canonical joints of :mod:`r2et_blender.core.skeleton`.
- Residuals are composed on the RIGHT: ``q^γ = q_A ⊗ Δq_s`` and ``q^{γ+φ} = q^γ ⊗ Δq_g``.
- Network outputs are de-standardised with the per-joint quaternion statistics of the training
  data (:class:`Normalization`), then normalised to unit length.
- The networks have no temporal part; a batch ``(B, T)`` of frames is evaluated as ``B·T`` poses
  at once (no per-frame Python loop), which gives the same result as evaluating frame by frame.
- Root motion is not learned: :class:`R2ETMethod` scales the source root trajectory by
  ``h_B / h_A`` exactly like Copy.

The final blend of the semantic and the shape results (:func:`blend_numpy`) uses numpy only, so
cached intermediates (``RetargetResult.info``) can be re-blended with new weights without
running the networks (:func:`reblend`).
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .blend import BLEND_MODES, blend_coefficients, blend_factors, blend_numpy, reblend  # noqa: F401
from ..r2et.torch_ops import qmul, qnormalize

from . import skeleton
from .contact_features import NUM_FEATURES as NUM_CONTACT_FEATURES
from .contact_features import absent as _absent_contact
from .contact_pull import NUM_INPUTS as NUM_PULL_INPUTS
from .contact_pull import pull_inputs_torch
from .semantic_inputs import NUM_INPUTS as NUM_SEMANTIC_INPUTS
from .semantic_inputs import semantic_inputs_torch
from .errors import R2ETError
from .numpy_model import SKELETON_RESIDUALS
from .types import Character, Motion, RetargetResult

__all__ = [
    "R2ETConfig",
    "PRESETS",
    "preset_config",
    "Normalization",
    "TransformerBlock",
    "SkeletonAwareModule",
    "ShapeAwareModule",
    "BalancingGate",
    "Discriminator",
    "discriminator_features",
    "R2ET",
    "R2ETOutput",
    "blend",
    "blend_numpy",
    "blend_factors",
    "blend_coefficients",
    "reblend",
    "R2ETMethod",
    "register_r2et",
    "quat_mul",
    "quat_normalize",
    "quat_canonical",
    "count_parameters",
    "SHAPE_JOINT_ORDER",
    "BLEND_MODES",
]

NUM_JOINTS = skeleton.NUM_JOINTS

SHAPE_JOINT_ORDER: tuple[int, ...] = tuple(j for limb in skeleton.LIMB_JOINTS.values() for j in limb)
"""Joints adjusted by ΔF_g, in the order of the limb MLPs' outputs (left arm, right arm, left leg,
right leg): (14, 15, 16, 18, 19, 20, 6, 7, 10, 11)."""


# ============================================================================ configuration


@dataclass
class R2ETConfig:
    """Sizes of the networks. The defaults are the reference sizes (the ``paper`` preset).

    Transformer blocks: the first block of an encoder maps ``token → width`` (no residual on the
    attention when they differ), later blocks ``width → width``.
    """

    name: str = "paper"
    # ΔF_s, rotation encoder
    q_token: int = 64
    q_width: int = 256
    q_heads: int = 4
    q_mlp: int = 512
    q_layers: int = 1
    # ΔF_s, skeleton encoder (shared by A and B)
    skel_token: int = 64
    skel_width: int = 128
    skel_heads: int = 2
    skel_mlp: int = 256
    skel_layers: int = 1
    # ΔF_s, per-joint decoder (input width = q_width + 2·skel_width)
    decoder_hidden: tuple[int, ...] = (128,)
    skeleton_residual: str = "data_mean"
    """How ΔF_s's raw output becomes Δq_s: ``data_mean`` (the reference) de-standardises with
    the data's per-joint quaternion mean and std, so the shared per-joint decoder must produce a
    different large constant for every joint just to output the identity (the Copy) and it starts
    far from it; ``identity`` (this project's) de-standardises about the identity,
    ``Δq_s = normalise(raw · std_j + (1, 0, 0, 0))``, and the decoder's last layer starts at
    zero, so an untrained module is exactly the Copy and learns residuals around it."""
    dropout: float = 0.2
    """Dropout of ΔF_s (attention output and MLPs of the transformer blocks)."""
    # ΔF_g: one MLP per limb, 220 → shape_hidden → 4·n
    shape_hidden: tuple[int, ...] = (256, 256)
    shape_dropout: float = 0.2
    # F_w: 220 → gate_hidden → 22, sigmoid
    gate_hidden: tuple[int, ...] = (512, 512, 256)
    gate_dropout: float = 0.0
    gate_ones_prob: float = 0.4
    """Training only: fraction of frames whose gate is replaced by all ones."""
    contact_features: bool = False
    """This project's addition (False = the reference): ΔF_g and F_w also see the per-frame
    contact features of :mod:`.contact_features` (where the target's hands and forearms are
    relative to its body under q^γ, and whether the source's hands touch the source's body), so
    that they can tell a hand resting on the body from one sinking into it."""
    contact_pull: bool = False
    """This project's addition (needs ``contact_features``): ΔF_g and F_w also see the
    :mod:`.contact_pull` inputs, the derivative of each hand's and forearm's distance to the body
    with respect to a residual rotation of each arm joint, in the joint's own frame."""
    semantic_inputs: bool = False
    """This project's addition (False = the reference): ΔF_s's per-joint tokens also carry the
    :mod:`.semantic_inputs` of the Copy (the gradient of the semantic loss with respect to each
    joint's residual rotation, and the joint's position on the target), computed in the same pass
    from q_A and the two skeletons."""
    strength: float = 0.8
    """Default global blend strength k at inference (k = 1 in training)."""
    # Discriminator (stage 1)
    window: int = 60
    disc_channels: tuple[int, ...] = (16, 32, 64, 64)
    disc_kernel: int = 4
    disc_stride: int = 2
    disc_padding: int = 1
    disc_leak: float = 0.2

    def __post_init__(self) -> None:
        self.validate()

    @property
    def embed_width(self) -> int:
        """Per-joint width of the decoder input: ``[q, γ_A, γ_B]``."""
        return self.q_width + 2 * self.skel_width

    def validate(self) -> None:
        for name in ("q_token", "q_width", "q_heads", "q_mlp", "skel_token", "skel_width",
                     "skel_heads", "skel_mlp", "window", "disc_kernel", "disc_stride"):
            if int(getattr(self, name)) < 1:
                raise R2ETError(f"R²ET config: {name} must be a positive integer")
        for name in ("q_layers", "skel_layers"):
            if int(getattr(self, name)) < 1:
                raise R2ETError(f"R²ET config: {name} must be at least 1")
        for token, width, heads, what in ((self.q_token, self.q_width, self.q_heads, "q"),
                                          (self.skel_token, self.skel_width, self.skel_heads, "skel")):
            if token % heads or width % heads:
                raise R2ETError(f"R²ET config: {what}_heads={heads} must divide {what}_token={token}"
                                f" and {what}_width={width}")
        if self.embed_width % 2:
            raise R2ETError("R²ET config: q_width + 2·skel_width must be even (positional encoding)")
        for name in ("dropout", "shape_dropout", "gate_dropout"):
            if not 0.0 <= float(getattr(self, name)) < 1.0:
                raise R2ETError(f"R²ET config: {name} must lie in [0, 1)")
        if self.contact_pull and not self.contact_features:
            raise R2ETError("R²ET config: contact_pull needs contact_features")
        if self.skeleton_residual not in SKELETON_RESIDUALS:
            raise R2ETError(f"R²ET config: skeleton_residual must be one of {', '.join(SKELETON_RESIDUALS)}")
        if not 0.0 <= float(self.gate_ones_prob) <= 1.0:
            raise R2ETError("R²ET config: gate_ones_prob must lie in [0, 1]")
        if self.disc_output_length(self.window) < 1:
            raise R2ETError(f"R²ET config: the discriminator gives no output for {self.window}-frame"
                            " windows (raise disc_padding or the window)")

    def disc_output_length(self, frames: int) -> int:
        """Number of discriminator scores for a ``frames``-long window (0 if too short)."""
        n = int(frames)
        for _ in range(len(self.disc_channels) + 1):
            n = (n + 2 * self.disc_padding - self.disc_kernel) // self.disc_stride + 1
            if n < 1:
                return 0
        return n

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "R2ETConfig":
        """Inverse of :meth:`to_dict`; missing fields take their defaults. Raises R2ETError on an
        unknown field or a value of the wrong type."""
        if not isinstance(data, Mapping):
            raise R2ETError(f"R²ET config must be a mapping, got {type(data).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise R2ETError(f"R²ET config has unknown field(s): {', '.join(map(str, unknown))}")
        defaults = cls()
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            default = getattr(defaults, key)
            kwargs[key] = _coerce(key, value, default)
        return cls(**kwargs)


def _coerce(key: str, value: Any, default: Any) -> Any:
    bad = R2ETError(f"R²ET config field {key} has a value of the wrong type: {value!r}")
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise bad
        return tuple(int(v) for v in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, int):
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise bad
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad
        return value
    raise bad  # pragma: no cover


PRESETS: dict[str, R2ETConfig] = {
    # Reference sizes: ΔF_s 445,892 parameters, ΔF_g 499,752, F_w 512,790 (1,458,434 in all).
    "paper": R2ETConfig(),
    # CPU-sized: ΔF_s 154,308, ΔF_g 194,088, F_w 162,966 (511,362 in all; ~2 MB float32).
    "cpu": R2ETConfig(
        name="cpu",
        q_token=64, q_width=128, q_heads=4, q_mlp=256,
        skel_token=64, skel_width=64, skel_heads=2, skel_mlp=128,
        decoder_hidden=(128,),
        shape_hidden=(128, 128),
        gate_hidden=(256, 256, 128),
        # No dropout in the limb MLPs: per-frame dropout makes their residuals flicker from frame to
        # frame, which the smoothness term (training config) then answers by shrinking them.
        # (skeleton_residual="identity" fitted the training pairs better, −11 % against Copy instead
        # of −7 %, but was worse than Copy on the validation split, +8 % instead of −3 %.)
        shape_dropout=0.0,
        # The limb MLPs and the gate also see where the hands and forearms are relative to the body
        # (core/contact_features.py): without it they could not tell a hand resting on the belly from
        # one sinking into it, and either left every arm alone or pushed every arm out.
        contact_features=True,
        # ΔF_s also sees the semantic loss's gradient at the Copy and the Copy's joint positions
        # (core/semantic_inputs.py): trained without them it stayed within 3 % of Copy's semantic
        # error on the validation split; 900 steps with them: −11.5 % (without: +5.8 %).
        semantic_inputs=True,
    ),
}


def preset_config(name: str) -> R2ETConfig:
    """A fresh copy of a named preset (``paper`` or ``cpu``)."""
    try:
        return R2ETConfig.from_dict(PRESETS[name].to_dict())
    except KeyError:
        raise R2ETError(f"Unknown R²ET preset '{name}'; available: {', '.join(PRESETS)}") from None


# ============================================================================ torch quaternions


quat_mul = qmul
"""Hamilton product ``a ⊗ b`` of ``(..., 4)`` tensors (:func:`.torch_ops.qmul`)."""
quat_normalize = qnormalize
"""``q / |q|`` over the last axis (:func:`.torch_ops.qnormalize`)."""


def absent_features(lead: tuple[int, ...]) -> torch.Tensor:
    """:func:`.contact_features.absent` as a float32 tensor."""
    return torch.as_tensor(_absent_contact(lead), dtype=torch.float32)


def input_width(config: R2ETConfig) -> int:
    """Per-frame input width of ΔF_g's limb MLPs and of F_w: 22 × 10, plus the contact features
    when the config has them, plus the contact pull inputs when it has those."""
    return (NUM_JOINTS * 10 + (NUM_CONTACT_FEATURES if config.contact_features else 0)
            + (NUM_PULL_INPUTS if config.contact_pull else 0))


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """Sign-flip ``(..., 4)`` quaternions so that ``w >= 0`` (same rotations)."""
    return torch.where(q[..., :1] < 0, -q, q)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ============================================================================ normalisation


class Normalization(nn.Module):
    """Data statistics (buffers): per-joint mean/std of quaternions (22×4) and of rest offsets
    (22×3), plus the mean shape descriptor φ (22×3) used for a source without a mesh.

    Quaternions are canonicalised to ``w >= 0`` before their statistics are taken and before they
    are standardised, so ``q`` and ``-q`` give the same network input. A standard deviation below
    ``eps`` (a component that never varies in the data) is replaced by 1.
    """

    def __init__(self, q_mean=None, q_std=None, offset_mean=None, offset_std=None, phi_mean=None):
        super().__init__()
        j = NUM_JOINTS

        def buf(value, shape, fill):
            if value is None:
                return torch.full(shape, float(fill))
            t = torch.as_tensor(np.asarray(value, dtype=np.float32) if not torch.is_tensor(value) else value,
                                dtype=torch.float32).clone()
            if tuple(t.shape) != shape:
                raise R2ETError(f"normalisation statistics have shape {tuple(t.shape)}, expected {shape}")
            return t

        self.register_buffer("q_mean", buf(q_mean, (j, 4), 0.0))
        self.register_buffer("q_std", buf(q_std, (j, 4), 1.0))
        self.register_buffer("offset_mean", buf(offset_mean, (j, 3), 0.0))
        self.register_buffer("offset_std", buf(offset_std, (j, 3), 1.0))
        self.register_buffer("phi_mean", buf(phi_mean, (j, 3), 0.0))
        if not (torch.all(self.q_std > 0) and torch.all(self.offset_std > 0)):
            raise R2ETError("normalisation standard deviations must be positive")

    KEYS = ("q_mean", "q_std", "offset_mean", "offset_std", "phi_mean")

    @classmethod
    def from_data(cls, rotations, offsets, shapes=None, eps: float = 1e-3) -> "Normalization":
        """Statistics of training data.

        ``rotations``: (..., 22, 4) local rotations (any leading dims, e.g. all frames of all
        clips); ``offsets``: (..., 22, 3) rest offsets of the characters; ``shapes``: optional
        (..., 22, 3) shape descriptors φ of the characters (their mean is stored).
        """
        q = np.asarray(rotations, dtype=np.float64).reshape(-1, NUM_JOINTS, 4)
        q = np.where(q[..., :1] < 0, -q, q)
        o = np.asarray(offsets, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)

        def std(x):
            s = x.std(axis=0)
            return np.where(s < eps, 1.0, s)

        phi = None if shapes is None else np.asarray(shapes, dtype=np.float64).reshape(-1, NUM_JOINTS, 3).mean(0)
        return cls(q.mean(0), std(q), o.mean(0), std(o), phi)

    def standardize_q(self, q: torch.Tensor) -> torch.Tensor:
        """(..., 22, 4) unit quaternions → standardised network input (w >= 0 first)."""
        return (quat_canonical(q) - self.q_mean) / self.q_std

    def destandardize_q(self, raw: torch.Tensor, joints: torch.Tensor | None = None) -> torch.Tensor:
        """(..., J, 4) raw network output → quaternion scale (not yet normalised). ``joints``
        selects the statistics' rows when J < 22."""
        if joints is None:
            return raw * self.q_std + self.q_mean
        return raw * self.q_std[joints] + self.q_mean[joints]

    def standardize_offsets(self, offsets: torch.Tensor) -> torch.Tensor:
        return (offsets - self.offset_mean) / self.offset_std

    def stats(self) -> dict[str, torch.Tensor]:
        """The statistics as a dict of CPU float32 tensors (see :attr:`KEYS`)."""
        return {k: getattr(self, k).detach().cpu().clone() for k in self.KEYS}

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> "Normalization":
        missing = [k for k in cls.KEYS if k not in stats]
        if missing:
            raise R2ETError(f"normalisation statistics lack {', '.join(missing)}")
        return cls(**{k: stats[k] for k in cls.KEYS})


# ============================================================================ building blocks


class Attention(nn.Module):
    """Multi-head self-attention mapping token width ``dim`` to ``out_dim`` (reference quirks:
    the q/k/v projections keep width ``dim`` and the heads split it; the scale is ``dim^-1/2``,
    the full token width, not the head width; the output projection maps ``dim → out_dim``)."""

    def __init__(self, dim: int, out_dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.scale = dim ** -0.5
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.proj = nn.Linear(dim, out_dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, t, d = x.shape
        q, k, v = self.qkv(x).reshape(n, t, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        attn = torch.softmax((q @ k.transpose(-1, -2)) * self.scale, dim=-1)  # (N, heads, t, t)
        out = (attn @ v).transpose(1, 2).reshape(n, t, d)
        return self.drop(self.proj(out))


class TransformerBlock(nn.Module):
    """Reference block: ``x = attn(x) (+ x when dim == out_dim)``; ``x = x + MLP(LayerNorm(x))``.

    Pre-LayerNorm on the MLP only; GELU; dropout after the attention projection and in the MLP.
    """

    def __init__(self, dim: int, out_dim: int, heads: int, mlp_hidden: int, dropout: float):
        super().__init__()
        self.residual = dim == out_dim
        self.attn = Attention(dim, out_dim, heads, dropout)
        self.norm = nn.LayerNorm(out_dim)
        self.mlp = nn.Sequential(
            nn.Linear(out_dim, mlp_hidden), nn.GELU(), nn.Dropout(dropout),
            nn.Linear(mlp_hidden, out_dim), nn.Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.attn(x)
        x = x + a if self.residual else a
        return x + self.mlp(self.norm(x))


class TokenEncoder(nn.Module):
    """Per-joint Linear(in → token) (shared by the joints) then transformer blocks."""

    def __init__(self, in_dim: int, token: int, width: int, heads: int, mlp: int, layers: int, dropout: float):
        super().__init__()
        self.embed = nn.Linear(in_dim, token)
        self.blocks = nn.Sequential(*[
            TransformerBlock(token if i == 0 else width, width, heads, mlp, dropout) for i in range(layers)
        ])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.embed(x))


def sinusoidal_encoding(length: int, width: int) -> torch.Tensor:
    """(length, width) sinusoidal positional encoding (sin on even channels, cos on odd)."""
    pos = torch.arange(length, dtype=torch.float64)[:, None]
    div = torch.exp(torch.arange(0, width, 2, dtype=torch.float64) * (-math.log(10000.0) / width))
    pe = torch.zeros(length, width, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe.float()


def mlp(sizes: Sequence[int], dropout: float) -> nn.Sequential:
    """Linear layers with ReLU (+ dropout) between them, none after the last."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


# ============================================================================ the three networks


class SkeletonAwareModule(nn.Module):
    """ΔF_s: standardised q_A (B, T, 22, 4) and standardised skeletons γ_A, γ_B (B, 22, 3) →
    raw Δq_s (B, T, 22, 4) (to be de-standardised and normalised by the caller). With the
    config's ``semantic_inputs`` each joint token is [q_j, the 6 :mod:`.semantic_inputs`].

    The skeleton codes are computed once per sequence and shared by its frames.
    """

    def __init__(self, config: R2ETConfig):
        super().__init__()
        c = config
        q_in = 4 + (NUM_SEMANTIC_INPUTS if c.semantic_inputs else 0)
        self.q_encoder = TokenEncoder(q_in, c.q_token, c.q_width, c.q_heads, c.q_mlp, c.q_layers, c.dropout)
        self.skel_encoder = TokenEncoder(3, c.skel_token, c.skel_width, c.skel_heads, c.skel_mlp,
                                         c.skel_layers, c.dropout)
        width = c.embed_width
        self.embed_scale = math.sqrt(width)
        self.register_buffer("positional", sinusoidal_encoding(NUM_JOINTS, width), persistent=False)
        self.decoder = mlp((width, *c.decoder_hidden, 4), 0.0)
        if c.skeleton_residual == "identity":  # raw 0 = the identity residual: start at the Copy
            with torch.no_grad():
                self.decoder[-1].weight.zero_()
                self.decoder[-1].bias.zero_()

    def forward(self, q: torch.Tensor, gamma_a: torch.Tensor, gamma_b: torch.Tensor) -> torch.Tensor:
        b, t, j, c = q.shape
        zq = self.q_encoder(q.reshape(b * t, j, c))                       # (B·T, 22, Wq)
        zs = self.skel_encoder(torch.cat((gamma_a, gamma_b), dim=0))      # (2B, 22, Ws)
        za, zb = zs[:b], zs[b:]
        # decoder(√W·[zq, za, zb] + PE): the first layer is linear, so its skeleton and
        # positional terms are computed once per sequence and broadcast over the frames
        # (the same function as concatenating per frame, without the (B·T, 22, W) tensor).
        first = self.decoder[0]
        wq, wa, wb = first.weight.split((zq.shape[-1], za.shape[-1], zb.shape[-1]), dim=1)
        per_seq = (self.embed_scale * (F.linear(za, wa) + F.linear(zb, wb))
                   + F.linear(self.positional, first.weight, first.bias))          # (B, 22, H)
        h = (self.embed_scale * F.linear(zq, wq)).reshape(b, t, j, -1) + per_seq[:, None]
        for layer in list(self.decoder)[1:]:
            h = layer(h)
        return h

    def forward_reference(self, q: torch.Tensor, gamma_a: torch.Tensor, gamma_b: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` written literally (per-frame concatenation); for tests."""
        b, t, j, c = q.shape
        zq = self.q_encoder(q.reshape(b * t, j, c))
        zs = self.skel_encoder(torch.cat((gamma_a, gamma_b), dim=0))
        ws = zs.shape[-1]
        za = zs[:b, None].expand(b, t, j, ws).reshape(b * t, j, ws)
        zb = zs[b:, None].expand(b, t, j, ws).reshape(b * t, j, ws)
        z = torch.cat((zq, za, zb), dim=-1) * self.embed_scale + self.positional
        return self.decoder(z).reshape(b, t, j, 4)


class ShapeAwareModule(nn.Module):
    """ΔF_g: four independent limb MLPs, input (…, 220) = 22 × [φ_A, φ_B, standardised q^γ]
    (then the contact features, with ``config.contact_features``) →
    raw Δq_g (…, 10, 4) for :data:`SHAPE_JOINT_ORDER` (other joints get the identity).

    The last layers start at zero weight and a bias that de-standardises to the identity
    quaternion (:meth:`reset_identity`), so an untrained module leaves the pose unchanged.
    """

    def __init__(self, config: R2ETConfig, normalization: Normalization | None = None):
        super().__init__()
        in_dim = input_width(config)
        self.limbs = nn.ModuleDict({
            name: mlp((in_dim, *config.shape_hidden, 4 * len(joints)), config.shape_dropout)
            for name, joints in skeleton.LIMB_JOINTS.items()
        })
        self.register_buffer("joints", torch.tensor(SHAPE_JOINT_ORDER, dtype=torch.long), persistent=False)
        self.reset_identity(normalization if normalization is not None else Normalization())

    @torch.no_grad()
    def reset_identity(self, normalization: Normalization) -> None:
        """Set every limb's last layer so that its output, after de-standardisation with
        ``normalization`` and normalisation, is exactly the identity rotation (up to float32
        rounding): weight 0, bias ``((1, 0, 0, 0) − mean_j) / std_j``."""
        ident = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        for name, joints in skeleton.LIMB_JOINTS.items():
            last = self.limbs[name][-1]
            idx = list(joints)
            mean = normalization.q_mean[idx].double()
            std = normalization.q_std[idx].double()
            last.weight.zero_()
            last.bias.copy_(((ident - mean) / std).reshape(-1).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        outs = [self.limbs[name](x).reshape(*lead, len(joints), 4)
                for name, joints in skeleton.LIMB_JOINTS.items()]
        return torch.cat(outs, dim=-2)


class BalancingGate(nn.Module):
    """F_w: (…, 220) = 22 × [standardised γ_B, φ_B, standardised q^γ] (then the contact features,
    with ``config.contact_features``) → w (…, 22) in (0, 1)."""

    def __init__(self, config: R2ETConfig):
        super().__init__()
        self.net = mlp((input_width(config), *config.gate_hidden, NUM_JOINTS), config.gate_dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(x))


def discriminator_features(positions: torch.Tensor, heights: torch.Tensor) -> torch.Tensor:
    """Discriminator input: per-frame mean over the joints of world joint positions (root motion
    integrated), divided by the character height. ``positions`` (B, T, 22, 3), ``heights`` (B,)
    → (B, T, 3)."""
    return positions.mean(dim=-2) / heights.reshape(-1, 1, 1)


class Discriminator(nn.Module):
    """Stage-1 motion discriminator on (B, T, 3) features (:func:`discriminator_features`).

    Conv1d stack 3→16→32→64→64→1 (kernel 4, stride 2, padding 1), LeakyReLU(0.2) after every
    hidden layer, batch norm on hidden layers 2–4 (none on the first and on the output layer),
    sigmoid. With padding 1 a 60-frame window gives 60→30→15→7→3→1, i.e. one score per window;
    windows shorter than 32 frames give no output (see :meth:`R2ETConfig.disc_output_length`).
    """

    def __init__(self, config: R2ETConfig | None = None):
        super().__init__()
        c = config or R2ETConfig()
        self.config = c
        chans = (3, *c.disc_channels)
        layers: list[nn.Module] = []
        for i in range(len(chans) - 1):
            layers.append(nn.Conv1d(chans[i], chans[i + 1], c.disc_kernel, c.disc_stride, c.disc_padding))
            if i > 0:
                layers.append(nn.BatchNorm1d(chans[i + 1]))
            layers.append(nn.LeakyReLU(c.disc_leak))
        layers.append(nn.Conv1d(chans[-1], 1, c.disc_kernel, c.disc_stride, c.disc_padding))
        self.net = nn.Sequential(*layers)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 3) → (B, L) pre-sigmoid scores (for ``binary_cross_entropy_with_logits``)."""
        if x.ndim != 3 or x.shape[-1] != 3:
            raise ValueError(f"discriminator input must be (B, T, 3), got {tuple(x.shape)}")
        if self.config.disc_output_length(x.shape[1]) < 1:
            raise ValueError(f"a {x.shape[1]}-frame window is too short for the discriminator")
        return self.net(x.transpose(1, 2)).squeeze(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 3) → (B, L) probabilities that the motion is real (L = 1 for T = 60)."""
        return torch.sigmoid(self.logits(x))


# ============================================================================ blending

"""Per-joint blend modes: ``learned`` uses t = k · gain_j · w_j (gain = the joint's user weight,
default 1); ``fixed`` uses the joint's user weight as t, ignoring w and k."""


def blend(q_sem, q_shape, w, strength: float = 0.8, joint_weights=None, joint_modes=None):
    """:func:`blend_numpy` for torch tensors (differentiable; same formula) or numpy arrays."""
    if not torch.is_tensor(q_sem):
        return blend_numpy(q_sem, q_shape, w, strength, joint_weights, joint_modes)
    weights, fixed = blend_coefficients(joint_weights, joint_modes)
    weights_t = torch.as_tensor(weights, dtype=w.dtype, device=w.device)
    fixed_t = torch.as_tensor(fixed, device=w.device)
    t = torch.where(fixed_t, weights_t.clamp(0.0, 1.0), (float(strength) * weights_t * w).clamp(0.0, 1.0))
    t = t[..., None]
    b = torch.where((q_sem * q_shape).sum(-1, keepdim=True) < 0, -q_shape, q_shape)
    return quat_normalize((1.0 - t) * q_sem + t * b)


# ============================================================================ the model


@dataclass
class R2ETOutput:
    """Every intermediate of one forward pass; all (B, T, 22, 4) unless noted."""

    q_copy: torch.Tensor
    """The input q_A (the Copy baseline)."""
    q_sem: torch.Tensor
    """q^γ = q_A ⊗ Δq_s (gradients reach ΔF_s)."""
    q_shape: torch.Tensor
    """q^{γ+φ} = q^γ ⊗ Δq_g, built on a detached q^γ (no gradient reaches ΔF_s)."""
    w: torch.Tensor
    """(B, T, 22) the gate's output F_w (before the training-time all-ones replacement)."""
    q: torch.Tensor
    """The final blend of q^γ (detached) and q^{γ+φ} with ``w_used`` and the forward's strength."""
    w_used: torch.Tensor
    """(B, T, 22) the weights used by the blend: ``w``, or ones on the replaced frames (training)."""
    ones_mask: torch.Tensor
    """(B, T) bool: frames whose gate was replaced by ones (all False in eval mode)."""
    dq_s: torch.Tensor
    """Δq_s (unit)."""
    dq_g: torch.Tensor
    """Δq_g (unit; identity except on the limb joints)."""


class R2ET(nn.Module):
    """ΔF_s + ΔF_g + F_w with their data statistics. See :meth:`forward`."""

    def __init__(self, config: R2ETConfig | None = None, normalization: Normalization | None = None):
        super().__init__()
        self.config = config or R2ETConfig()
        self.normalization = normalization if normalization is not None else Normalization()
        self.skeleton_module = SkeletonAwareModule(self.config)
        self.shape_module = ShapeAwareModule(self.config, self.normalization)
        self.gate = BalancingGate(self.config)

    def set_normalization(self, normalization: Normalization, reset_shape_identity: bool = True) -> None:
        """Replace the statistics (before training). By default the shape module's last layers are
        re-initialised to the identity for the new statistics (this discards their weights)."""
        self.normalization = normalization.to(self.q_device)
        if reset_shape_identity:
            self.shape_module.reset_identity(self.normalization)

    @property
    def q_device(self) -> torch.device:
        return self.normalization.q_mean.device

    def stage_parameters(self, stage: int) -> list[nn.Parameter]:
        """Parameters trained in stage 1 (ΔF_s) or stage 2 (ΔF_g and F_w)."""
        if stage == 1:
            return list(self.skeleton_module.parameters())
        if stage == 2:
            return list(self.shape_module.parameters()) + list(self.gate.parameters())
        raise ValueError("stage must be 1 or 2")

    def parameter_counts(self) -> dict[str, int]:
        counts = {"skeleton_module": count_parameters(self.skeleton_module),
                  "shape_module": count_parameters(self.shape_module),
                  "gate": count_parameters(self.gate)}
        counts["total"] = sum(counts.values())
        return counts

    def skeleton_stage(self, q_A: torch.Tensor, gamma_A: torch.Tensor,
                       gamma_B: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ΔF_s: (q^γ, Δq_s) of raw q_A (B, T, 22, 4) and raw offsets (B, 22, 3)."""
        norm = self.normalization
        g_a = norm.standardize_offsets(gamma_A)
        g_b = norm.standardize_offsets(gamma_B)
        q_tokens = norm.standardize_q(q_A)
        if self.config.semantic_inputs:
            # in float64, as the numpy backend computes them, so that both feed the same numbers
            extra = semantic_inputs_torch(q_A.double(), gamma_A.double(), gamma_B.double()).to(q_tokens.dtype)
            q_tokens = torch.cat((q_tokens, extra), dim=-1)
        raw_s = self.skeleton_module(q_tokens, g_a, g_b)
        if self.config.skeleton_residual == "identity":
            ident = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=raw_s.dtype, device=raw_s.device)
            dq_s = quat_normalize(raw_s * norm.q_std + ident)
        else:
            dq_s = quat_normalize(norm.destandardize_q(raw_s))
        return quat_mul(q_A, dq_s), dq_s

    def shape_stage(self, q_sem_d: torch.Tensor, gamma_B: torch.Tensor, phi_A: torch.Tensor,
                    phi_B: torch.Tensor, contact=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """ΔF_g and F_w on a (detached) q^γ (B, T, 22, 4): (q^{γ+φ}, w (B, T, 22), Δq_g);
        ``contact`` as in :meth:`forward`."""
        norm = self.normalization
        b, t, j, _ = q_sem_d.shape
        g_b = norm.standardize_offsets(gamma_B)
        q_in = norm.standardize_q(q_sem_d)

        def per_frame(x):  # (B, 22, 3) → (B, T, 22, 3)
            return x[:, None].expand(b, t, j, 3)

        shape_in = torch.cat((per_frame(phi_A), per_frame(phi_B), q_in), dim=-1).reshape(b, t, j * 10)
        gate_in = torch.cat((per_frame(g_b), per_frame(phi_B), q_in), dim=-1).reshape(b, t, j * 10)
        if self.config.contact_features:
            feats = absent_features((b, t)) if contact is None else contact(q_sem_d)
            feats = torch.as_tensor(feats, dtype=shape_in.dtype, device=shape_in.device)
            if tuple(feats.shape) != (b, t, NUM_CONTACT_FEATURES):
                raise ValueError(f"contact features must be ({b}, {t}, {NUM_CONTACT_FEATURES}), got {tuple(feats.shape)}")
            if self.config.contact_pull:  # in float64, as the numpy backend computes them
                pull = pull_inputs_torch(q_sem_d.double(), gamma_B.double(), feats.double()).to(feats.dtype)
                feats = torch.cat((feats, pull), dim=-1)
            shape_in = torch.cat((shape_in, feats), dim=-1)
            gate_in = torch.cat((gate_in, feats), dim=-1)

        joints = self.shape_module.joints
        dq_limbs = quat_normalize(norm.destandardize_q(self.shape_module(shape_in), joints))
        dq_g = torch.zeros_like(q_sem_d)
        dq_g[..., 0] = 1.0
        dq_g = dq_g.index_copy(2, joints, dq_limbs)
        q_shape = q_sem_d.index_copy(2, joints, quat_mul(q_sem_d.index_select(2, joints), dq_limbs))
        return q_shape, self.gate(gate_in), dq_g

    def forward(self, q_A: torch.Tensor, gamma_A: torch.Tensor, gamma_B: torch.Tensor,
                phi_A: torch.Tensor, phi_B: torch.Tensor, strength: float = 1.0,
                contact=None) -> R2ETOutput:
        """Retarget a batch of poses.

        Args:
            q_A: (B, T, 22, 4) unit quaternions, the source local rotations (raw, not standardised).
            gamma_A, gamma_B: (B, 22, 3) rest offsets of source and target (raw, metres).
            phi_A, phi_B: (B, 22, 3) shape descriptors (zeros for a character without a mesh).
            strength: global blend strength k of the final ``q`` (1 in training).
            contact: with ``config.contact_features``, a callable mapping the (detached) q^γ
                (B, T, 22, 4) to the contact features (B, T, NUM_CONTACT_FEATURES) (tensor or
                array); None = no body geometry known (:func:`.contact_features.absent`).
        """
        if q_A.ndim != 4 or q_A.shape[2:] != (NUM_JOINTS, 4):
            raise ValueError(f"q_A must be (B, T, 22, 4), got {tuple(q_A.shape)}")
        b, t, j, _ = q_A.shape
        for name, x in (("gamma_A", gamma_A), ("gamma_B", gamma_B), ("phi_A", phi_A), ("phi_B", phi_B)):
            if tuple(x.shape) != (b, j, 3):
                raise ValueError(f"{name} must be ({b}, 22, 3), got {tuple(x.shape)}")
        q_sem, dq_s = self.skeleton_stage(q_A, gamma_A, gamma_B)
        # ΔF_g and F_w see a detached q^γ: stage 2 never updates ΔF_s.
        q_sem_d = q_sem.detach()
        q_shape, w, dq_g = self.shape_stage(q_sem_d, gamma_B, phi_A, phi_B, contact)
        p = self.config.gate_ones_prob
        if self.training and p > 0:
            ones_mask = torch.rand(b, t, device=w.device) < p
            w_used = torch.where(ones_mask[..., None], torch.ones_like(w), w)
        else:
            ones_mask = torch.zeros(b, t, dtype=torch.bool, device=w.device)
            w_used = w
        q = blend(q_sem_d, q_shape, w_used, strength)
        return R2ETOutput(q_copy=q_A, q_sem=q_sem, q_shape=q_shape, w=w, q=q, w_used=w_used,
                          ones_mask=ones_mask, dq_s=dq_s, dq_g=dq_g)


# ============================================================================ retargeting method


from ..r2et.inference import DEFAULT_SMOOTHING_S, InferenceSettings, character_shape  # noqa: E402,F401  (re-exported)


class R2ETMethod(InferenceSettings):
    """R²ET behind the :class:`~r2et_blender.core.methods.RetargetMethod` interface.

    Inference runs in eval mode under ``torch.no_grad`` on all frames, in chunks of
    ``chunk_frames``; the result is deterministic. Root motion is Copy's (scaled by h_B / h_A).

    φ_B comes from the target's mesh (zeros without one). The source motion carries no mesh, so
    φ_A is ``source_shape`` when set (e.g. from the source character's mesh), else the training
    data's mean φ (``Normalization.phi_mean``); with a meshless target, φ_A = φ_B = 0. The shape
    module and the gate run in every case.

    ``info`` of the result holds the intermediates ``q_copy``, ``q_sem``, ``q_shape`` (T, 22, 4),
    ``w`` (T, 22) as numpy, plus the blend settings, for :func:`reblend`. The paper's ablations
    are blend settings: w/oGW = ``strength=0``; w/oW = ``joint_modes="fixed"`` (weights 1).
    """

    name = "r2et"
    label = "R²ET"
    description = "Residual retargeting network (R²ET, CVPR 2023): skeleton- and shape-aware"

    def __init__(self, model: R2ET, strength: float | None = None, joint_weights=None, joint_modes=None,
                 source_shape=None, chunk_frames: int = 2048, meta: dict | None = None,
                 smoothing_s: float = DEFAULT_SMOOTHING_S, guard: bool = True,
                 contact_step: bool = True, checks: bool = True):
        self.model = model
        self._set_inference(model.config.strength if strength is None else strength, joint_weights, joint_modes,
                            source_shape, chunk_frames, smoothing_s, meta or {}, guard, contact_step, checks)

    @classmethod
    def from_file(cls, path, **kwargs) -> "R2ETMethod":
        from ..r2et.model_io import load_model

        model, _config, meta = load_model(path)
        return cls(model, meta=meta, **kwargs)

    def _device(self) -> torch.device:
        return next(self.model.parameters()).device

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        from ..r2et import inference as r2et_inference

        model = self.model
        dev = self._device()

        class Networks:
            @staticmethod
            def skeleton(q, g_a, g_b):
                t = [torch.as_tensor(x, device=dev) for x in (q, g_a, g_b)]
                return model.skeleton_stage(*t)[0].cpu().double().numpy()

            @staticmethod
            def shape(q_sem, g_b, p_a, p_b, contact):
                t = [torch.as_tensor(x, device=dev) for x in (q_sem, g_b, p_a, p_b)]
                out = model.shape_stage(*t, contact=lambda q: contact(q.cpu().numpy()))
                return out[0].cpu().double().numpy(), out[1].cpu().double().numpy()

        was_training = model.training
        model.eval()
        try:
            with torch.no_grad():
                return r2et_inference.retarget(self, motion, character, Networks,
                                               model.normalization.phi_mean.detach().cpu().double().numpy(),
                                               contact_features=bool(model.config.contact_features))
        finally:
            model.train(was_training)


_LOADED: dict[tuple[str, float], tuple[R2ET, dict]] = {}


def load_bundled(path) -> tuple[R2ET, dict]:
    """(model, meta) from a weights file, loaded once per file version (shared by the variants)."""
    from ..r2et.model_io import load_model

    key = (os.path.abspath(os.fspath(path)), os.path.getmtime(path))
    if key not in _LOADED:
        model, _config, meta = load_model(path)
        _LOADED.clear()
        _LOADED[key] = (model, meta)
    return _LOADED[key]


def register_r2et(path, **method_kwargs) -> None:
    """Register the method ``r2et`` with weights from ``path`` (loaded once, on first use; reloaded
    if the file changes)."""
    from . import methods
    from ..r2et.model_io import load_model

    path = os.fspath(path)

    def factory() -> R2ETMethod:
        key = (os.path.abspath(path), os.path.getmtime(path) if os.path.exists(path) else -1.0)
        if key not in _LOADED:
            model, _config, meta = load_model(path)
            _LOADED.clear()
            _LOADED[key] = (model, meta)
        model, meta = _LOADED[key]
        return R2ETMethod(model, meta=meta, **method_kwargs)

    methods.register_method("r2et", factory)
