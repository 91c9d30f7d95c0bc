"""The composed R²ET model in PyTorch: :class:`R2ET` runs ΔF_s, ΔF_g and F_w
(:mod:`.torch_networks`) on a batch of poses and blends their results (:func:`blend`).
:class:`.methods.R2ETMethod` plugs it into the method registry; training builds on it.

Everything follows ``shared/docs/r2et-reference.md`` §2. Conventions:

- Quaternions are ``(w, x, y, z)``, Hamilton product (:func:`.torch_quaternion.multiply`, the twin of
  :func:`..core.quaternion.multiply`); rotations are local, T-pose relative, on the 22 canonical
  joints of :mod:`..core.skeleton`.
- Residuals are composed on the RIGHT: ``q^γ = q_A ⊗ Δq_s`` and ``q^{γ+φ} = q^γ ⊗ Δq_g``.
- Network outputs are de-standardised with the per-joint quaternion statistics of the training
  data (:class:`Normalization`), then normalised to unit length.
- The networks have no temporal part; a batch ``(B, T)`` of frames is evaluated as ``B·T`` poses
  at once (no per-frame Python loop), which gives the same result as evaluating frame by frame.
- Root motion is not learned: the methods scale the source root trajectory by ``h_B / h_A``
  exactly like Copy.

At inference the blend of the semantic and the shape results is numpy's
(:func:`..core.blend.blend_numpy`), so cached intermediates (``RetargetResult.info``) can be
re-blended with new weights without running the networks (:func:`..core.blend.reblend`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..core import skeleton
from ..core.blend import blend_coefficients, blend_numpy
from ..core.contact_features import NUM_FEATURES as NUM_CONTACT_FEATURES
from ..core.contact_features import absent as _absent_contact
from .config import R2ETConfig
from .torch_inputs import pull_inputs_torch, semantic_inputs_torch
from .torch_networks import BalancingGate, Normalization, ShapeAwareModule, SkeletonAwareModule, count_parameters
from . import torch_quaternion as TQ

__all__ = ["R2ET", "R2ETOutput", "blend"]

NUM_JOINTS = skeleton.NUM_JOINTS


def absent_contact(lead: tuple[int, ...]) -> torch.Tensor:
    """:func:`..core.contact_features.absent` as a float32 tensor."""
    return torch.as_tensor(_absent_contact(lead), dtype=torch.float32)


def blend(q_sem, q_shape, w, strength: float = 0.8, joint_weights=None, joint_modes=None):
    """:func:`..core.blend.blend_numpy` for torch tensors (differentiable; same formula) or numpy
    arrays. Per-joint modes: ``learned`` uses t = k · gain_j · w_j (gain = the joint's user
    weight, default 1); ``fixed`` uses the joint's user weight as t, ignoring w and k."""
    if not torch.is_tensor(q_sem):
        return blend_numpy(q_sem, q_shape, w, strength, joint_weights, joint_modes)
    weights, fixed = blend_coefficients(joint_weights, joint_modes)
    weights_t = torch.as_tensor(weights, dtype=w.dtype, device=w.device)
    fixed_t = torch.as_tensor(fixed, device=w.device)
    t = torch.where(fixed_t, weights_t.clamp(0.0, 1.0), (float(strength) * weights_t * w).clamp(0.0, 1.0))
    t = t[..., None]
    b = torch.where((q_sem * q_shape).sum(-1, keepdim=True) < 0, -q_shape, q_shape)
    return TQ.normalize((1.0 - t) * q_sem + t * b)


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
            dq_s = TQ.normalize(raw_s * norm.q_std + ident)
        else:
            dq_s = TQ.normalize(norm.destandardize_q(raw_s))
        return TQ.multiply(q_A, dq_s), dq_s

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
            feats = absent_contact((b, t)) if contact is None else contact(q_sem_d)
            feats = torch.as_tensor(feats, dtype=shape_in.dtype, device=shape_in.device)
            if tuple(feats.shape) != (b, t, NUM_CONTACT_FEATURES):
                raise ValueError(f"contact features must be ({b}, {t}, {NUM_CONTACT_FEATURES}), got {tuple(feats.shape)}")
            if self.config.contact_pull:  # in float64, as the numpy backend computes them
                pull = pull_inputs_torch(q_sem_d.double(), gamma_B.double(), feats.double()).to(feats.dtype)
                feats = torch.cat((feats, pull), dim=-1)
            shape_in = torch.cat((shape_in, feats), dim=-1)
            gate_in = torch.cat((gate_in, feats), dim=-1)

        joints = self.shape_module.joints
        dq_limbs = TQ.normalize(norm.destandardize_q(self.shape_module(shape_in), joints))
        dq_g = torch.zeros_like(q_sem_d)
        dq_g[..., 0] = 1.0
        dq_g = dq_g.index_copy(2, joints, dq_limbs)
        q_shape = q_sem_d.index_copy(2, joints, TQ.multiply(q_sem_d.index_select(2, joints), dq_limbs))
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
