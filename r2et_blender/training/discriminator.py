"""The stage-1 motion discriminator of training (``shared/docs/r2et-reference.md`` §2): it tells
real motions from ΔF_s's retargets by the mean joint trajectory. Only training uses it; its sizes
(``window``, ``disc_*``) live in :class:`..r2et.config.R2ETConfig` because every weights file
carries them.
"""
from __future__ import annotations

import torch
from torch import nn

from ..r2et.config import R2ETConfig

__all__ = ["Discriminator", "discriminator_features"]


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
