"""The R²ET networks in PyTorch (``shared/docs/r2et-reference.md`` §2): the data statistics
(:class:`Normalization`), the transformer blocks, the skeleton-aware module ΔF_s, the
shape-aware module ΔF_g and the balancing gate F_w. :mod:`.torch_model` composes them;
:mod:`.numpy_networks` is their torch-free twin for inference.

Quaternions are ``(w, x, y, z)``; rotations are local, T-pose relative, on the 22 canonical joints
of :mod:`..core.skeleton`. The networks have no temporal part: a batch ``(B, T)`` of frames is
evaluated as ``B·T`` poses at once.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..core import skeleton
from ..core.errors import R2ETError
from ..core.semantic_inputs import NUM_INPUTS as NUM_SEMANTIC_INPUTS
from . import config as config_module
from .config import SHAPE_JOINT_ORDER, R2ETConfig, input_width
from .numerics import sinusoidal_encoding

__all__ = ["Normalization", "Attention", "TransformerBlock", "TokenEncoder", "mlp", "SkeletonAwareModule",
           "ShapeAwareModule", "BalancingGate", "quat_canonical", "count_parameters"]

NUM_JOINTS = skeleton.NUM_JOINTS


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """Sign-flip ``(..., 4)`` quaternions so that ``w >= 0`` (same rotations)."""
    return torch.where(q[..., :1] < 0, -q, q)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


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
        # softmax(q kᵀ · scale) v in one fused kernel (the same function as the literal
        # products and softmax, without their (N, heads, t, t) temporaries and copies)
        out = F.scaled_dot_product_attention(q, k, v, scale=self.scale)            # (N, heads, t, d/h)
        return self.drop(self.proj(out.transpose(1, 2).reshape(n, t, d)))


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
        self.register_buffer("positional", torch.from_numpy(sinusoidal_encoding(NUM_JOINTS, width)),
                             persistent=False)
        self.decoder = mlp((width, *c.decoder_hidden, 4), 0.0)
        if c.skeleton_residual == "identity":  # raw 0 = the identity residual: start at the Copy
            with torch.no_grad():
                self.decoder[-1].weight.zero_()
                self.decoder[-1].bias.zero_()

    def forward(self, q: torch.Tensor, gamma_a: torch.Tensor, gamma_b: torch.Tensor) -> torch.Tensor:
        b, t, j, c = q.shape
        zs = self.skel_encoder(torch.cat((gamma_a, gamma_b), dim=0))      # (2B, 22, Ws)
        step = config_module.BLOCK_FRAMES
        if t > step:   # frames are independent: blocks whose tokens stay in the cache
            return torch.cat([self.forward_frames(q[:, s:s + step], zs) for s in range(0, t, step)], dim=1)
        return self.forward_frames(q, zs)

    def forward_frames(self, q: torch.Tensor, zs: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` of a block of frames, with the skeleton codes ``zs`` (2B, 22, Ws)."""
        b, t, j, c = q.shape
        zq = self.q_encoder(q.reshape(b * t, j, c))                       # (B·T, 22, Wq)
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
        in_dim = input_width(config.contact_features, config.contact_pull)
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
        self.net = mlp((input_width(config.contact_features, config.contact_pull), *config.gate_hidden, NUM_JOINTS), config.gate_dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(x))
