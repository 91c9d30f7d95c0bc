"""The ``optim`` baseline: per clip, gradient descent from Copy on the same objectives R²ET is
trained with — motion semantics (normalised joint-distance matrices against the source), the
repulsive body field at the limb vertices and, where the source's hands touch its body, the
attractive field at the hands. It is the post-processing approach the paper contrasts itself
with: it marks how much quality a per-clip optimisation buys, and at what time.

Variables: a rotation residual (axis-angle) for each of the 10 limb joints per frame, composed on
the right of Copy's rotations. Canonical frame, metres. Needs torch.
"""
from __future__ import annotations

import numpy as np
import torch

from ..core import skeleton as S
from ..core.methods import Copy
from ..r2et.torch_ops import forward_kinematics, skin
from ..r2et import torch_quaternion as TQ
from ..core.types import Character, Motion, RetargetResult
from ..dataset.characters import tensors_from_character
from .data import TrainCharacter
from .losses import semantic_matrix

SHAPE_JOINT_INDEX = torch.tensor(S.SHAPE_JOINTS)
LIMB_SETS = ("left_arm", "right_arm", "left_leg", "right_leg")


def axis_angle_quat(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle → (..., 4) unit quaternions (smooth at 0)."""
    angle = torch.sqrt((v * v).sum(-1, keepdim=True) + 1e-12)
    half = 0.5 * angle
    return torch.cat([torch.cos(half), v * (torch.sin(half) / angle)], dim=-1)


class OptimRetarget:
    name = "optim"
    label = "Optimisation"
    description = "per-clip gradient descent from Copy on semantic, repulsive and attractive objectives"

    def __init__(self, iterations: int = 80, lr: float = 0.03, semantic: float = 100.0, repulsive: float = 1.0,
                 attractive: float = 1.0, smooth: float = 10.0, vertices_per_limb: int = 128, seed: int = 0):
        self.iterations, self.lr = iterations, lr
        self.w_sem, self.w_rep, self.w_att, self.w_smooth = semantic, repulsive, attractive, smooth
        self.vertices_per_limb = vertices_per_limb
        self.seed = seed
        self._cache: dict[int, TrainCharacter] = {}

    def _body(self, ch: Character) -> TrainCharacter:
        key = id(ch)
        if key not in self._cache:
            self._cache[key] = TrainCharacter(tensors_from_character(ch))
        return self._cache[key]

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        res = Copy().retarget(motion, character)
        res.method = self.name
        if not character.has_mesh or motion.num_frames == 0:
            return res
        rng = np.random.default_rng(self.seed)
        body = self._body(character)
        f32 = torch.float32
        q_copy = torch.as_tensor(res.rotations, dtype=f32)
        off_b = body.offsets
        h = body.height
        q_src = torch.as_tensor(motion.rotations, dtype=f32)
        off_a = torch.as_tensor(motion.offsets, dtype=f32)
        zero_root = torch.zeros(3)
        with torch.no_grad():
            sem_src = semantic_matrix(forward_kinematics(q_src, off_a, zero_root)[1])
        limb_idx = {k: torch.as_tensor(body.sample(rng, k, self.vertices_per_limb)) for k in LIMB_SETS}
        hand_idx = {k: torch.as_tensor(body.sample(rng, k, self.vertices_per_limb)) for k in ("left_hand", "right_hand")}
        touching = self._source_contacts(motion, rng)
        root = torch.as_tensor(res.root_positions, dtype=f32)
        delta = torch.zeros((motion.num_frames, len(S.SHAPE_JOINTS), 3), requires_grad=True)
        opt = torch.optim.Adam([delta], lr=self.lr)
        for _ in range(self.iterations):
            q = q_copy.clone()
            q[:, SHAPE_JOINT_INDEX] = TQ.normalize(TQ.multiply(q_copy[:, SHAPE_JOINT_INDEX], axis_angle_quat(delta)))
            world, pos = forward_kinematics(q, off_b, root)
            local = pos - pos[:, :1]
            loss = self.w_sem * ((semantic_matrix(local) - sem_src) ** 2).sum((-1, -2)).mean()
            for k, idx in limb_idx.items():
                if len(idx):
                    x = skin(body.vertices[idx], body.weights[idx], body.tpose, world, pos)
                    loss = loss + self.w_rep * 1000.0 * (body.sampler.inside(x, world, pos) / h).mean()
            for k, idx in hand_idx.items():
                if len(idx) and touching.get(k) is not None and touching[k].any():
                    x = skin(body.vertices[idx], body.weights[idx], body.tpose, world, pos)
                    d = body.sampler.outside(x, world, pos).mean(-1)
                    loss = loss + self.w_att * 1000.0 * (d[touching[k]] / h).mean()
            if motion.num_frames > 2:
                acc = delta[2:] - 2 * delta[1:-1] + delta[:-2]
                loss = loss + self.w_smooth * (acc ** 2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            q = q_copy.clone()
            q[:, SHAPE_JOINT_INDEX] = TQ.normalize(TQ.multiply(q_copy[:, SHAPE_JOINT_INDEX], axis_angle_quat(delta)))
        res.rotations = q.double().numpy()
        res.rotations /= np.linalg.norm(res.rotations, axis=-1, keepdims=True)
        res.info["iterations"] = self.iterations
        return res

    def _source_contacts(self, motion: Motion, rng) -> dict[str, torch.Tensor | None]:
        """Frames where the source's hands touch its body (by its own fields), if its body is known."""
        src = motion.source
        if src is None or not src.has_mesh:
            return {}
        body = self._body(src)
        q = torch.as_tensor(motion.rotations, dtype=torch.float32)
        world, pos = forward_kinematics(q, body.offsets, torch.as_tensor(motion.root_positions, dtype=torch.float32))
        out = {}
        with torch.no_grad():
            for k in ("left_hand", "right_hand"):
                idx = torch.as_tensor(body.sample(rng, k, self.vertices_per_limb))
                if len(idx) == 0:
                    out[k] = None
                    continue
                x = skin(body.vertices[idx], body.weights[idx], body.tpose, world, pos)
                near = body.sampler.outside(x, world, pos, truncate=False).min(-1).values <= 0.02
                inside = body.sampler.inside(x, world, pos).max(-1).values > 0
                out[k] = near | inside
        return out
