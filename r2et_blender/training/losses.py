"""The R²ET training losses (reference §3), in torch, batched over (B, T).

Conventions: quaternions ``(w, x, y, z)``, local T-pose-relative rotations on the 22 canonical
joints; positions in metres, divided by the character height where a loss compares characters.
"Mean" is over every element (``nn.MSELoss`` style) unless said otherwise.

- :func:`reconstruction_loss` (L_rec) and :func:`consistency_loss` (L_cons) share
  :func:`pose_loss`: squared error of root-centred FK joint positions (÷ height, weight 2 on
  knees, feet, upper arms and forearms) + squared error of the quaternion components after
  aligning each quaternion to the reference's hemisphere.
- :func:`twist_loss` (L_rot): mean of ``max(0, |twist| − 100°)²`` (radians²) over every joint but
  the root, the twist being the swing–twist angle about the joint's T-pose bone direction
  (:data:`r2et_blender.core.tpose.TPOSE_DIRECTIONS`; local frames are world-aligned in the
  T-pose, so that is also the bone axis in the joint's own frame).
- :func:`semantic_loss` (L_sem): per frame the 22×22 root-centred joint distance matrix with rows
  divided by their sums; squared L2 norm of the difference between source and retarget (summed
  over the matrix entries), averaged over frames.
- Adversarial: :func:`world_positions` integrates the root motion (yaw rate and facing-frame
  velocity → world), :func:`motion_features` makes the discriminator input (mean joint position
  per frame ÷ height), :func:`generator_loss` / :func:`discriminator_loss` are vanilla GAN BCE.
- :func:`shape_terms`: the stage-2 repulsive terms per limb and the attractive term, with the
  reference's gradient routing (see there), and :func:`gate_regularizer` (L_reg).

Deviation from the reference (attractive term): the pull onto the body is applied only on
frames where the performer A's own hand touches A's body (one of A's hand vertices within
``contact_threshold``, 2 cm, of A's body or inside it, by A's distance fields). The reference
pulls every hand that comes within the truncation distance (20 cm) of the body, which also drags
hands that merely pass near the body onto it; the contact gate keeps the term to the contacts
the source motion really has. Optionally (``nearest``, on in the cpu preset) the term measures the
hand's nearest vertex instead of the mean over its vertices (see :func:`shape_terms`).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ..core import skeleton
from ..r2et.torch_model import blend
from ..r2et.torch_ops import forward_kinematics, skin
from ..r2et import torch_quaternion as TQ
from ..core.tpose import TPOSE_DIRECTIONS
from ..core.skeleton import LIMB_NAMES
from .data import HAND_JOINTS, Batch, TrainCharacter

__all__ = [
    "POSITION_WEIGHT_JOINTS",
    "position_weights",
    "align_hemisphere",
    "local_positions",
    "pose_loss",
    "reconstruction_loss",
    "consistency_loss",
    "twist_angles",
    "twist_loss",
    "semantic_matrix",
    "semantic_loss",
    "yaw_quaternion",
    "world_positions",
    "motion_features",
    "generator_loss",
    "discriminator_loss",
    "gate_regularizer",
    "contact_masks",
    "shape_terms",
]

J = skeleton.JOINT_INDEX
POSITION_WEIGHT_JOINTS: tuple[int, ...] = tuple(J[n] for n in (
    "LeftLeg", "RightLeg", "LeftFoot", "RightFoot", "LeftArm", "RightArm", "LeftForeArm", "RightForeArm"))
"""Joints whose position error counts twice (knees, feet, upper arms, forearms)."""


def position_weights(dtype=torch.float32) -> torch.Tensor:
    w = torch.ones(skeleton.NUM_JOINTS, dtype=dtype)
    w[list(POSITION_WEIGHT_JOINTS)] = 2.0
    return w


def align_hemisphere(q: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``q`` sign-flipped per quaternion into ``ref``'s hemisphere (same rotations)."""
    return torch.where((q * ref).sum(-1, keepdim=True) < 0, -q, q)


def local_positions(q: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Root-centred joint positions (B, T, 22, 3) of local rotations (B, T, 22, 4) on skeletons
    (B, 22, 3) (the root rotation applies; the root sits at the origin)."""
    offs = offsets[:, None].to(q.dtype)
    return forward_kinematics(q, offs, root=q.new_zeros(q.shape[:-2] + (3,)))[1]


def pose_loss(q: torch.Tensor, offsets: torch.Tensor, height: torch.Tensor,
              q_ref: torch.Tensor, offsets_ref: torch.Tensor, height_ref: torch.Tensor,
              mask: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted position MSE (÷ height) + quaternion-component MSE of ``q`` against ``q_ref``.

    ``q``/``q_ref`` (B, T, 22, 4), ``offsets`` (B, 22, 3), ``height`` (B,); ``mask`` (B,) bool
    selects the samples (0 when none is selected)."""
    if mask is not None:
        if not bool(mask.any()):
            return q.sum() * 0.0
        q, offsets, height = q[mask], offsets[mask], height[mask]
        q_ref, offsets_ref, height_ref = q_ref[mask], offsets_ref[mask], height_ref[mask]
    p = local_positions(q, offsets) / height[:, None, None, None]
    p_ref = local_positions(q_ref, offsets_ref) / height_ref[:, None, None, None]
    w = position_weights(q.dtype).to(q.device)[:, None]
    pos = (w * (p - p_ref) ** 2).mean()
    quat = ((align_hemisphere(q, q_ref) - q_ref) ** 2).mean()
    return pos + quat


def reconstruction_loss(q_sem: torch.Tensor, batch: Batch) -> torch.Tensor:
    """L_rec on the pairs whose target is the source character itself."""
    return pose_loss(q_sem, batch.gamma_B, batch.height_B, batch.q_A, batch.gamma_A, batch.height_A, mask=batch.same)


def consistency_loss(q: torch.Tensor, q_stage1: torch.Tensor, batch: Batch) -> torch.Tensor:
    """L_cons: the final result against the frozen stage-1 result, both on B's skeleton."""
    q_ref = q_stage1.detach()
    return pose_loss(q, batch.gamma_B, batch.height_B, q_ref, batch.gamma_B, batch.height_B)


_AXES = torch.as_tensor(TPOSE_DIRECTIONS / np.linalg.norm(TPOSE_DIRECTIONS, axis=1, keepdims=True).clip(1e-12),
                        dtype=torch.float32)


def twist_angles(q: torch.Tensor) -> torch.Tensor:
    """(..., 22) twist angle magnitude (radians, in [0, π]) of local rotations (..., 22, 4)
    about each joint's T-pose bone direction (swing–twist decomposition)."""
    axes = _AXES.to(q.device, q.dtype)
    p = (q[..., 1:] * axes).sum(-1)
    return 2.0 * torch.atan2(p.abs(), q[..., 0].abs())


def twist_loss(q: torch.Tensor, limit_deg: float = 100.0) -> torch.Tensor:
    """L_rot: mean over batch, frames and joints 1..21 of ``max(0, |twist| − limit)²``."""
    excess = F.relu(twist_angles(q)[..., 1:] - math.radians(limit_deg))
    return (excess ** 2).mean()


def semantic_matrix(positions: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """(..., 22, 22) pairwise joint distances, each row divided by its sum: the differentiable twin
    of :func:`..core.semantic_inputs.semantic_matrix` (the definition, used by the benchmark and the
    checks). ``eps`` under the square root keeps the gradient finite where two joints coincide (the
    diagonal, zeroed afterwards); it shifts an off-diagonal distance by at most √eps ≈ 3e-5 m."""
    diff = positions[..., :, None, :] - positions[..., None, :, :]
    d = torch.sqrt((diff ** 2).sum(-1) + eps)
    n = positions.shape[-2]
    d = d * (1.0 - torch.eye(n, dtype=d.dtype, device=d.device))
    return d / d.sum(-1, keepdim=True).clamp_min(eps)


def semantic_loss(q: torch.Tensor, offsets: torch.Tensor, q_src: torch.Tensor, offsets_src: torch.Tensor) -> torch.Tensor:
    """L_sem between the retarget (q on ``offsets``) and the source (q_src on ``offsets_src``):
    per frame the squared L2 norm of the difference of the two normalised distance matrices
    (sum over the 22×22 entries), averaged over frames and samples."""
    s = semantic_matrix(local_positions(q, offsets))
    with torch.no_grad():
        s_src = semantic_matrix(local_positions(q_src, offsets_src))
    return ((s - s_src) ** 2).sum((-1, -2)).mean()


def smoothness_loss(q: torch.Tensor, q_ref: torch.Tensor, offsets: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
    """This project's addition (not in the reference): the networks act on each frame alone, so a
    residual that changes quickly with the pose adds jitter Copy does not have. Penalise the
    difference between the joint accelerations of the result (``q`` on ``offsets``) and of Copy
    (``q_ref``, the input rotations, on the same skeleton): squared second differences over time of
    root-centred positions, divided by the height², summed over x, y, z, averaged over samples,
    frames and joints, × 10⁴ (so that a residual adding 0.01 h/frame² costs about 1)."""
    if q.shape[1] < 3:
        return q.sum() * 0.0
    p = local_positions(q, offsets)
    with torch.no_grad():
        p_ref = local_positions(q_ref, offsets)
    def acc(x):
        return x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]
    h = height.to(q.dtype)[:, None, None, None]
    return 1e4 * (((acc(p) - acc(p_ref)) / h) ** 2).sum(-1).mean()


# ----------------------------------------------------------------------------- adversarial


def yaw_quaternion(yaw: torch.Tensor) -> torch.Tensor:
    """(..., 4) rotations by ``yaw`` radians about +Y."""
    h = 0.5 * yaw
    z = torch.zeros_like(h)
    return torch.stack((torch.cos(h), z, torch.sin(h), z), dim=-1)


def world_positions(q: torch.Tensor, offsets: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """World joint positions (B, T, 22, 3) with the root motion integrated.

    ``q`` (B, T, 22, 4) local rotations with the root relative to the facing frame, ``offsets``
    (B, 22, 3), ``velocity`` (B, T, 4) = facing-frame root velocity (m/frame) and yaw rate
    (rad/frame) already scaled for this skeleton. The facing yaw starts at 0 and the root at
    (0, rest hips height, 0); frame t's step moves from t to t + 1 (as
    :func:`r2et_blender.core.root_motion.from_facing`)."""
    b, t = q.shape[:2]
    zero = velocity.new_zeros(b, 1)
    yaw = torch.cat((zero, torch.cumsum(velocity[:, :-1, 3], dim=1)), dim=1)
    yq = yaw_quaternion(yaw).to(q.dtype)
    step = TQ.rotate(yq, velocity[..., :3].to(q.dtype))
    start = torch.zeros(b, 1, 3, dtype=q.dtype, device=q.device)
    start[..., 1] = offsets[:, None, 0, 1].to(q.dtype)
    root = start + torch.cat((torch.zeros_like(step[:, :1]), torch.cumsum(step[:, :-1], dim=1)), dim=1)
    q_world = torch.cat((TQ.multiply(yq, q[..., 0, :])[..., None, :], q[..., 1:, :]), dim=-2)
    return forward_kinematics(q_world, offsets[:, None].to(q.dtype), root=root)[1]


def motion_features(q: torch.Tensor, offsets: torch.Tensor, velocity: torch.Tensor,
                    height: torch.Tensor) -> torch.Tensor:
    """Discriminator input (B, T, 3): per-frame mean over the joints of the world positions,
    divided by the height."""
    pos = world_positions(q, offsets, velocity)
    return pos.mean(dim=-2) / height.reshape(-1, 1, 1).to(pos.dtype)


def generator_loss(disc, fake: torch.Tensor) -> torch.Tensor:
    """Vanilla (non-saturating) GAN loss of the retargeter: BCE(D(fake), real)."""
    logits = disc.logits(fake)
    return F.binary_cross_entropy_with_logits(logits, torch.ones_like(logits))


def discriminator_loss(disc, real: torch.Tensor, fake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """BCE(D(real), 1) + BCE(D(fake), 0) on detached inputs; returns (loss, real scores, fake
    scores) (scores are probabilities, detached)."""
    lr = disc.logits(real.detach())
    lf = disc.logits(fake.detach())
    loss = (F.binary_cross_entropy_with_logits(lr, torch.ones_like(lr))
            + F.binary_cross_entropy_with_logits(lf, torch.zeros_like(lf)))
    return loss, torch.sigmoid(lr).detach(), torch.sigmoid(lf).detach()


# ----------------------------------------------------------------------------- stage-2 terms


def gate_regularizer(w: torch.Tensor) -> torch.Tensor:
    """L_reg = Σ w² / (2 · batch) over the gate outputs (B, T, 22), where the batch counts frames:
    the reference's networks run per frame, so its batch is a batch of frames. (Counting
    sequences instead makes the term 60× stronger and closes the gate within a few steps.)"""
    return (w ** 2).sum() / (2.0 * w.shape[0] * w.shape[1])


def _groups(chars: np.ndarray):
    """(character, index) per distinct character of a batch; the index is a slice when the
    character's samples are contiguous (the sampler sorts batches by target), which avoids a
    gather and its scatter in the backward pass."""
    chars = np.asarray(chars)
    for c in np.unique(chars):
        idx = np.flatnonzero(chars == c)
        if idx[-1] - idx[0] + 1 == len(idx):
            yield int(c), slice(int(idx[0]), int(idx[-1]) + 1)
        else:
            yield int(c), torch.as_tensor(idx)


def _zero_root(q: torch.Tensor) -> torch.Tensor:
    return q.new_zeros(q.shape[:-2] + (3,))


def contact_masks(batch: Batch, characters: Sequence[TrainCharacter], threshold: float = 0.02) -> dict[str, torch.Tensor]:
    """{"left_hand", "right_hand"}: (B, T) bool, frames where A's own hand touches A's body (a
    sampled hand vertex within ``threshold`` metres of A's body parts, or inside them)."""
    b, t = batch.q_A.shape[:2]
    out = {name: torch.zeros(b, t, dtype=torch.bool) for name in HAND_JOINTS}
    with torch.no_grad():
        rot, pos = forward_kinematics(batch.q_A, batch.gamma_A[:, None], root=_zero_root(batch.q_A))
        for c, idx in _groups(batch.char_A):
            ch = characters[c]
            names = [n for n in HAND_JOINTS if len(batch.samples[c][n])]
            if not names or ch.sampler.num_parts == 0:
                continue
            counts = [len(batch.samples[c][n]) for n in names]
            verts = np.concatenate([batch.samples[c][n] for n in names])
            x = skin(ch.vertices, ch.weights, ch.tpose, rot[idx], pos[idx], vertex_indices=verts)
            d_all = ch.sampler.outside(x, rot[idx], pos[idx], truncate=False)
            for name, d in zip(names, torch.split(d_all, counts, dim=-1)):
                out[name][idx] = (d < threshold).any(-1)
    return out


def _scale_grad(x: torch.Tensor, factor: float) -> torch.Tensor:
    """``x`` in value, ``factor ·`` its gradient in the backward pass."""
    if factor == 1.0:
        return x
    return factor * x + (1.0 - factor) * x.detach()


HAND_LIMB = {"left_hand": "left_arm", "right_hand": "right_arm"}
"""The limb whose shape MLP moves each hand."""


def shape_terms(out, batch: Batch, characters: Sequence[TrainCharacter], *, dead_zones=(3.0, 6.0, 10.0, 15.0),
                scale: float = 1000.0, contact: dict[str, torch.Tensor] | None = None,
                attract_truncation: float = 0.2, gate_factor: float = 0.5, route: bool = True,
                attract_to_arms: bool = False, arm_factor: float = 1.0,
                two_sided: bool = False, nearest: bool = False) -> dict[str, torch.Tensor]:
    """Stage-2 repulsive terms ``R_<limb>`` and the attractive term ``attract``.

    Geometry: B's mesh is skinned (LBS) with the final rotations on B's skeleton; the repulsive
    term of limb ℓ samples B's inside-distance field at (subsampled) vertices of ℓ, takes per
    frame the mean × ``scale`` / h_B, zeroes frames below ℓ's dead zone and averages over frames
    and samples. The attractive term samples B's outside-distance field (0 beyond the truncation)
    at B's hand vertices on the frames where A's same hand touches A's body (``contact``), per
    frame the mean × ``scale`` / h_B, averaged over the two hands, frames and samples.

    Gradient routing (``route=True``, reference §3): the values are those of the final rotations,
    but each ``R_ℓ`` is computed from rotations in which the shape residuals of the OTHER limbs
    are detached, and ``attract`` from rotations in which all shape residuals are detached; the
    gate's output enters every term through a ``gate_factor`` (0.5) gradient scale. Summing the
    terms with weight 1 therefore gives limb MLP ℓ exactly ∇R_ℓ and the gate exactly
    ``0.5 · ∇(Σ_ℓ R_ℓ + A)``, in one backward pass. ``attract_to_arms`` (this project's
    addition; the reference routes the attraction to the gate only): the arm MLPs also get the
    attraction's gradient, scaled by ``arm_factor``, so they learn to keep a touching hand on the
    body instead of pushing it away with the rest of the arm (each hand moves with its own arm
    only, so each arm MLP sees its own hand's term). ``two_sided`` (also this project's): the
    attraction adds the hand vertices' inside distance, pulling a touching hand to the surface
    from inside too instead of letting it sink in. ``nearest`` (this project's): per frame the
    attraction is the signed distance of the hand's NEAREST sampled vertex to the body (outside
    minus inside distance; its positive part, or with ``two_sided`` its magnitude; 0 when it is
    beyond the truncation) instead of the mean over the hand's vertices. The mean is smallest
    when the whole hand is buried, so it rewards sinking a touching hand into the body; the
    nearest vertex is what "touching" means (the benchmark's contact distance is the same
    minimum), and the repulsive term keeps the rest of the hand out. With ``route=False`` every
    term is computed from ``out.q`` with plain gradients (for tests and monitoring).
    """
    q_sem = out.q_sem.detach()
    q_shape = out.q_shape
    b, t = q_sem.shape[:2]
    if route:
        w = _scale_grad(out.w_used, gate_factor)
        versions = []
        for limb in LIMB_NAMES:
            others = [j for name in LIMB_NAMES if name != limb for j in skeleton.LIMB_JOINTS[name]]
            mask = torch.zeros(skeleton.NUM_JOINTS, dtype=torch.bool, device=q_sem.device)
            mask[others] = True
            qs = torch.where(mask[:, None], q_shape.detach(), q_shape)
            versions.append(blend(q_sem, qs, w, 1.0))
        if attract_to_arms:  # the hands' version: the arms' residuals live (gradient × arm_factor)
            arms = torch.zeros(skeleton.NUM_JOINTS, dtype=torch.bool, device=q_sem.device)
            arms[[j for name in set(HAND_LIMB.values()) for j in skeleton.LIMB_JOINTS[name]]] = True
            versions.append(blend(q_sem, torch.where(arms[:, None], _scale_grad(q_shape, arm_factor),
                                                     q_shape.detach()), w, 1.0))
        else:
            versions.append(blend(q_sem, q_shape.detach(), w, 1.0))
        stacked = torch.stack(versions)                               # (5, B, T, 22, 4)
    else:
        stacked = out.q[None].expand(len(LIMB_NAMES) + 1, *out.q.shape)
    offs = batch.gamma_B[None, :, None].to(stacked.dtype)
    rot, pos = forward_kinematics(stacked, offs, root=_zero_root(stacked))
    h_b = batch.height_B.to(stacked.dtype)
    zero = stacked.sum() * 0.0
    rep = {limb: zero for limb in LIMB_NAMES}
    attract = zero
    hands = list(HAND_JOINTS)
    for c, idx in _groups(batch.char_B):
        ch = characters[int(c)]
        if ch.sampler.num_parts == 0:
            continue
        hb = h_b[idx][:, None]
        samples = batch.samples[int(c)]
        # each limb's vertices skinned with its own version, sampled in one call (the body parts'
        # transforms are the same in every version and do not depend on the trained modules)
        pts, counts = [], []
        for k, limb in enumerate(LIMB_NAMES):
            verts = samples[limb]
            counts.append(len(verts))
            if len(verts):
                pts.append(skin(ch.vertices, ch.weights, ch.tpose, rot[k, idx], pos[k, idx], vertex_indices=verts))
        if pts:
            d_all = ch.sampler.inside(torch.cat(pts, dim=-2), rot[0, idx], pos[0, idx])   # (n, T, ΣV)
            for k, (limb, d) in enumerate(zip(LIMB_NAMES, torch.split(d_all, counts, dim=-1))):
                if counts[k] == 0:
                    continue
                per_frame = d.mean(-1) * scale / hb
                per_frame = torch.where(per_frame > float(dead_zones[k]), per_frame, torch.zeros_like(per_frame))
                rep[limb] = rep[limb] + per_frame.mean(-1).sum()
        if contact is None:
            continue
        masks = [contact[name][idx].to(stacked.dtype) for name in hands]
        counts = [len(samples[name]) if bool(m.any()) else 0 for name, m in zip(hands, masks)]
        if not sum(counts):
            continue
        k = len(LIMB_NAMES)
        xs = []
        for name, n in zip(hands, counts):
            if not n:
                continue
            xs.append(skin(ch.vertices, ch.weights, ch.tpose, rot[k, idx], pos[k, idx], vertex_indices=samples[name]))
        x = torch.cat(xs, dim=-2)
        if nearest:
            trunc = min(attract_truncation, ch.sampler.truncation)
            signed = (ch.sampler.outside(x, rot[k, idx], pos[k, idx], truncate=False)
                      - ch.sampler.inside(x, rot[k, idx], pos[k, idx]))
            parts = iter(torch.split(signed, [c for c in counts if c], dim=-1))
            for n, m in zip(counts, masks):
                if not n:
                    continue
                near = next(parts).min(-1).values                         # (n, T) metres
                gap = near.abs() if two_sided else F.relu(near)
                gap = torch.where(near < trunc, gap, torch.zeros_like(gap))
                attract = attract + 0.5 * (gap * scale / hb * m).mean(-1).sum()
            continue
        d_all = ch.sampler.outside(x, rot[k, idx], pos[k, idx], truncate=True)
        if attract_truncation < ch.sampler.truncation:
            d_all = torch.where(d_all < attract_truncation, d_all, torch.zeros_like(d_all))
        if two_sided:  # to the surface from inside as well: a touching hand rests on the body
            d_all = d_all + ch.sampler.inside(x, rot[k, idx], pos[k, idx])
        for n, m, d in zip(counts, masks, torch.split(d_all, counts, dim=-1)):
            if n:
                per_frame = d.mean(-1) * scale / hb * m
                attract = attract + 0.5 * per_frame.mean(-1).sum()
    result = {f"R_{limb}": rep[limb] / b for limb in LIMB_NAMES}
    result["attract"] = attract / b
    return result
