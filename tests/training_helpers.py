"""Shared pieces of the training tests (:mod:`test_training`): tiny configs, synthetic
characters and motions (module-scoped fixtures, imported by name into the test modules that use
them), quaternion helpers and hand-built batches. torch is required (the importers skip first).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from r2et_blender.core import quaternion as Q
from r2et_blender.core import skeleton
from r2et_blender.core.skeleton import LIMB_NAMES
from r2et_blender.training import synthetic
from r2et_blender.training.config import StageConfig, TrainConfig
from r2et_blender.training.data import Batch, TrainCharacter

WINDOW = 32
TINY_MODEL = dict(q_token=8, q_width=16, q_heads=2, q_mlp=16, skel_token=8, skel_width=8, skel_heads=2, skel_mlp=8,
                  decoder_hidden=[16], shape_hidden=[16], gate_hidden=[16], dropout=0.0, shape_dropout=0.0)
J = skeleton.JOINT_INDEX


def tiny_config(**kw) -> TrainConfig:
    base = dict(preset="tiny", model=dict(TINY_MODEL), stage1=StageConfig(2, 3, 2, 1e-3, 1),
                stage2=StageConfig(2, 3, 2, 1e-3, 1), window=WINDOW, threads=1, vertex_samples=16)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def characters():
    """Three small characters of different build; the third bleeds leg weights across the crotch."""
    return [
        synthetic.synthetic_character("slim", scale=1.0, width=0.9, limb_radius=0.035),
        synthetic.synthetic_character("broad", scale=1.1, width=1.4, limb_radius=0.05),
        synthetic.synthetic_character("short", scale=0.85, width=1.1, cross_leg_weight=0.2),
    ]


@pytest.fixture(scope="module")
def train_chars(characters):
    return [TrainCharacter(c) for c in characters]


@pytest.fixture(scope="module")
def motions():
    return synthetic.synthetic_motions(num_clips=3, frames=60, window=WINDOW, seed=1)


def identity(shape) -> torch.Tensor:
    q = torch.zeros(*shape, 4)
    q[..., 0] = 1.0
    return q


def axis_angle(axis, angle) -> torch.Tensor:
    return torch.as_tensor(Q.from_axis_angle(np.asarray(axis, dtype=np.float64), float(angle)), dtype=torch.float32)


def manual_batch(train_chars, q_A, char_a, char_b, samples=64) -> Batch:
    """A batch with given poses (B, T, 22, 4) played on characters ``char_a`` → ``char_b``."""
    b, t = q_A.shape[:2]
    rng = np.random.default_rng(0)
    ga = torch.stack([train_chars[i].offsets for i in char_a])
    gb = torch.stack([train_chars[i].offsets for i in char_b])
    vel = torch.zeros(b, t, 4)
    s = {c: {name: train_chars[c].sample(rng, name, samples) for name in (*LIMB_NAMES, "left_hand", "right_hand")}
         for c in set(char_a) | set(char_b)}
    return Batch(q_A=q_A, vel_A=vel, vel_B=vel.clone(), gamma_A=ga, gamma_B=gb,
                 phi_A=torch.stack([train_chars[i].phi for i in char_a]),
                 phi_B=torch.stack([train_chars[i].phi for i in char_b]),
                 height_A=torch.tensor([train_chars[i].height for i in char_a]),
                 height_B=torch.tensor([train_chars[i].height for i in char_b]),
                 same=torch.as_tensor(np.asarray(char_a) == np.asarray(char_b)),
                 char_A=np.asarray(char_a), char_B=np.asarray(char_b), window_index=np.zeros(b, np.int64), samples=s)


class FakeOut:
    """The R2ETOutput fields the shape terms read, for a fixed final pose."""

    def __init__(self, q):
        self.q = q
        self.q_sem = q.detach()
        self.q_shape = q
        self.w_used = torch.ones(q.shape[:-1])
        self.w = self.w_used
