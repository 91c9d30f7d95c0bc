"""Training data: the cached motions, the training characters and a seeded batch sampler.

Pairing rule (reference §3): for each sample a training window of the motion data is "played"
on a performer character A (Copy: the same local rotations on A's skeleton, A's mesh), and the
target B is A itself with probability ``same_character_prob`` (0.5; only those pairs get L_rec),
otherwise another training character chosen uniformly.

Root motion: the cached velocity belongs to the Bandai Namco performer skeleton of its clip
(``offsets``), so it is scaled by ``h_A / h_performer`` for A and by ``h_B / h_performer`` for B
(that is ``v_B = v_A · h_B / h_A``, as in Copy); the yaw rate is unchanged. Heights are the
reference bone-length sums (:func:`r2et_blender.core.skeleton.height`).

Everything a batch holds is drawn from a numpy ``Generator`` given by the caller; the trainer
derives one per (seed, stage, epoch), so the data order is deterministic and a resumed run sees
the same batches as an uninterrupted one.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..core import body, kinematics, skeleton
from ..r2et.torch_ops import FieldSampler
from ..core.skeleton import LIMB_NAMES

__all__ = ["MotionData", "TrainCharacter", "Batch", "BatchSampler", "load_motion_data", "load_characters",
           "character_files", "HAND_JOINTS"]

HAND_JOINTS: dict[str, int] = {"left_hand": skeleton.JOINT_INDEX["LeftHand"],
                               "right_hand": skeleton.JOINT_INDEX["RightHand"]}


# ============================================================================ motions


@dataclass
class MotionData:
    """Concatenated training clips (the layout of ``CACHE/dataset/train.npz``)."""

    rotations: np.ndarray
    """(N, 22, 4) float32 canonical local rotations, root relative to the facing frame."""
    velocity: np.ndarray
    """(N, 4) float32 (vx, vy, vz, ω_y): root velocity in the facing frame (m/frame), yaw rate."""
    offsets: np.ndarray
    """(clips, 22, 3) performer skeleton of each clip."""
    clip_lengths: np.ndarray
    windows: np.ndarray
    """(W,) start indices of the training windows."""
    window: int = 60
    clip_of_window: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.rotations = np.asarray(self.rotations, dtype=np.float32)
        self.velocity = np.asarray(self.velocity, dtype=np.float32)
        self.offsets = np.asarray(self.offsets, dtype=np.float32)
        self.clip_lengths = np.asarray(self.clip_lengths, dtype=np.int64)
        ends = np.cumsum(self.clip_lengths)
        starts = ends - self.clip_lengths
        w = np.asarray(self.windows, dtype=np.int64)
        clip = np.searchsorted(ends, w, side="right")
        ok = (clip < len(ends))
        ok[ok] &= w[ok] + self.window <= ends[clip[ok]]
        ok[ok] &= w[ok] >= starts[clip[ok]]
        self.windows = w[ok]
        self.clip_of_window = clip[ok]
        if len(self.windows) == 0:
            raise ValueError(f"no training window of {self.window} frames in the motion data")
        self.performer_heights = skeleton.height(self.offsets.astype(np.float64))

    @property
    def num_windows(self) -> int:
        return int(len(self.windows))

    @property
    def num_frames(self) -> int:
        return int(len(self.rotations))


def load_motion_data(cache, split: str = "train", window: int = 60) -> MotionData:
    """``CACHE/dataset/<split>.npz`` as :class:`MotionData` (its ``train_windows``)."""
    path = Path(cache) / "dataset" / f"{split}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: build the dataset first (`python -m r2et_blender dataset`)")
    with np.load(path) as z:
        windows = z["train_windows"]
        if window != 60:  # the cache holds 60-frame windows (stride 30): re-derive for other sizes
            from ..dataset.build import windows as make_windows

            windows = make_windows(z["clip_lengths"], window, max(1, window // 2), cover_end=True)
        return MotionData(z["rotations"], z["velocity"], z["offsets"], z["clip_lengths"], windows, window)


# ============================================================================ characters


class TrainCharacter:
    """One training character as torch tensors (float32, CPU): skeleton, φ, T-pose mesh, skin
    weights, vertex index sets of the limbs and hands, and its :class:`FieldSampler`."""

    def __init__(self, tensors):
        """``tensors``: a :class:`r2et_blender.dataset.characters.CharacterTensors` (or any object
        with ``name, offsets, phi, vertices, weights, fields`` and optionally ``vertex_sets``)."""
        self.name = str(tensors.name)
        self.split = str(getattr(tensors, "split", ""))
        offsets = np.asarray(tensors.offsets, dtype=np.float64)
        self.offsets = torch.as_tensor(offsets, dtype=torch.float32)
        self.height = float(skeleton.height(offsets))
        self.tpose = torch.as_tensor(kinematics.rest_positions(offsets), dtype=torch.float32)
        self.phi = torch.as_tensor(np.asarray(tensors.phi, dtype=np.float32))
        self.vertices = torch.as_tensor(np.asarray(tensors.vertices, dtype=np.float32))
        weights = np.asarray(tensors.weights, dtype=np.float32)
        self.weights = torch.as_tensor(weights)
        sets = getattr(tensors, "vertex_sets", None) or body.vertex_sets(weights)
        dom = body.dominant_joint(weights)
        self.sets: dict[str, np.ndarray] = {k: np.asarray(sets[k], dtype=np.int64) for k in LIMB_NAMES}
        for name, j in HAND_JOINTS.items():
            self.sets[name] = np.flatnonzero(dom == j).astype(np.int64)
        self.sampler = FieldSampler(tensors.fields)

    def sample(self, rng: np.random.Generator, name: str, count: int) -> np.ndarray:
        """``count`` vertex indices of set ``name`` (without replacement when it has enough)."""
        idx = self.sets[name]
        if len(idx) == 0:
            return idx
        if len(idx) <= count:
            return idx.copy()
        return np.sort(rng.choice(idx, size=count, replace=False))


def character_files(directory) -> list[Path]:
    """Character files (.glb/.gltf/.fbx/.blend) in a folder, sorted by name."""
    d = Path(directory)
    return sorted(p for p in d.iterdir() if p.suffix.lower() in (".glb", ".gltf", ".fbx", ".blend"))


def load_characters(directory, cache, split: str = "train", progress: bool = True) -> list:
    """``CharacterTensors`` of the characters in ``directory`` whose card says ``split``
    (through :func:`r2et_blender.dataset.characters.build_characters`, cached)."""
    from ..dataset.characters import build_characters

    files = []
    for p in character_files(directory):
        card = p.with_suffix(".json")
        if card.is_file() and json.loads(card.read_text()).get("split") == split:
            files.append(p)
    if not files:
        raise FileNotFoundError(f"no character with split '{split}' in {directory}")
    return build_characters(files, Path(cache), progress=progress)


# ============================================================================ batches


@dataclass
class Batch:
    """One training batch (B samples of T frames)."""

    q_A: torch.Tensor          # (B, T, 22, 4)
    vel_A: torch.Tensor        # (B, T, 4) root velocity scaled for A
    vel_B: torch.Tensor        # (B, T, 4) root velocity scaled for B
    gamma_A: torch.Tensor      # (B, 22, 3)
    gamma_B: torch.Tensor
    phi_A: torch.Tensor
    phi_B: torch.Tensor
    height_A: torch.Tensor     # (B,)
    height_B: torch.Tensor
    same: torch.Tensor         # (B,) bool: B is A
    char_A: np.ndarray         # (B,) character indices
    char_B: np.ndarray
    window_index: np.ndarray   # (B,) indices into MotionData.windows
    samples: dict = field(default_factory=dict)
    """{character index: {set name: vertex indices}} for the characters used as A or B."""

    @property
    def size(self) -> int:
        return int(self.q_A.shape[0])


_JITTER_GROUPS = [np.array(g) for g in ((1, 2, 3, 4, 5), (6, 7, 8, 9, 10, 11, 12, 13), (14, 15, 16, 17, 18, 19, 20, 21))]
"""Joint groups scaled together by the skeleton jitter: spine and head, legs, arms (both sides)."""


def _heights(gamma: torch.Tensor) -> torch.Tensor:
    return gamma[:, list(skeleton.HEIGHT_JOINTS)].norm(dim=-1).sum(-1)


class BatchSampler:
    """Draws :class:`Batch` es from motions × characters with a caller-given numpy Generator."""

    def __init__(self, motions: MotionData, characters: list[TrainCharacter], same_character_prob: float = 0.5,
                 vertex_samples: int = 96):
        if not characters:
            raise ValueError("training needs at least one character")
        self.motions = motions
        self.characters = characters
        self.same_prob = float(same_character_prob)
        self.vertex_samples = int(vertex_samples)
        self._gamma = torch.stack([c.offsets for c in characters])
        self._phi = torch.stack([c.phi for c in characters])
        self._height = torch.tensor([c.height for c in characters], dtype=torch.float32)

    @staticmethod
    def _jitter(rng, gamma_a, gamma_b, same, sigma):
        b = gamma_a.shape[0]
        fa = np.exp(rng.normal(0.0, sigma, size=(b, len(_JITTER_GROUPS))))
        fb = np.where(same[:, None], fa, np.exp(rng.normal(0.0, sigma, size=(b, len(_JITTER_GROUPS)))))
        out = []
        for gamma, f in ((gamma_a, fa), (gamma_b, fb)):
            scale = torch.ones(gamma.shape[:2], dtype=gamma.dtype)
            for k, g in enumerate(_JITTER_GROUPS):
                scale[:, g] = torch.as_tensor(f[:, k:k + 1], dtype=gamma.dtype)
            out.append(gamma * scale[..., None])
        return out[0], out[1]

    def epoch_order(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` window indices: concatenated random permutations of all windows."""
        n = self.motions.num_windows
        reps = -(-count // n)
        return np.concatenate([rng.permutation(n) for _ in range(reps)])[:count]

    @staticmethod
    def _posture_jitter(rng, q: torch.Tensor, sigma_deg: float) -> torch.Tensor:
        """``q`` (B, T, 22, 4) with every non-root joint's local rotation composed (on the right)
        with a random rotation held over the window: axis uniform, angle |N(0, σ)|."""
        b, _, j, _ = q.shape
        axis = rng.normal(size=(b, j, 3))
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-9)
        angle = np.abs(rng.normal(0.0, np.radians(sigma_deg), size=(b, j, 1)))
        angle[:, 0] = 0.0
        r = np.concatenate((np.cos(angle / 2), axis * np.sin(angle / 2)), axis=-1)
        r = torch.as_tensor(r, dtype=q.dtype)[:, None].expand_as(q)
        w1, x1, y1, z1 = q.unbind(-1)
        w2, x2, y2, z2 = r.unbind(-1)
        return torch.stack((w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2), dim=-1)

    def _mix(self, rng, gamma_a, gamma_b, same):
        """Each skeleton blended with another training character's: (1 − t)·γ + t·γ', t ~ U(0, 1)
        (A = B pairs keep one skeleton)."""
        b = gamma_a.shape[0]
        nc = self._gamma.shape[0]
        out = []
        for gamma in (gamma_a, gamma_b):
            partner = self._gamma[rng.integers(0, nc, size=b)]
            t = torch.as_tensor(rng.random(b), dtype=gamma.dtype)[:, None, None]
            out.append((1.0 - t) * gamma + t * partner)
        mixed_b = torch.where(torch.as_tensor(same)[:, None, None], out[0], out[1])
        return out[0], mixed_b

    def batch(self, rng: np.random.Generator, window_index: np.ndarray, skeleton_jitter: float = 0.0,
              posture_jitter_deg: float = 0.0, skeleton_mix: bool = False) -> Batch:
        """A batch of the given windows; ``skeleton_jitter`` > 0 scales the spine, arm and leg
        offsets of A and B by random factors exp(N(0, σ)) (stage 1 only: see TrainConfig);
        ``posture_jitter_deg`` > 0 offsets each joint's rotation by a random rotation held over the
        window; ``skeleton_mix`` blends each skeleton with another training character's (see
        TrainConfig)."""
        m = self.motions
        window_index = np.asarray(window_index, dtype=np.int64)
        b = len(window_index)
        t = m.window
        nc = len(self.characters)
        char_a = rng.integers(0, nc, size=b)
        same = rng.random(b) < self.same_prob if nc > 1 else np.ones(b, dtype=bool)
        other = rng.integers(0, max(1, nc - 1), size=b)
        char_b = np.where(same, char_a, np.where(other >= char_a, other + 1, other) if nc > 1 else char_a)
        # grouped by target character (contiguous slices in the shape losses); a batch is a set
        order = np.argsort(char_b, kind="stable")
        window_index, char_a, char_b, same = window_index[order], char_a[order], char_b[order], same[order]
        starts = m.windows[window_index]
        frames = starts[:, None] + np.arange(t)[None]
        q = torch.as_tensor(m.rotations[frames])
        if posture_jitter_deg > 0:
            q = self._posture_jitter(rng, q, posture_jitter_deg)
        vel = torch.as_tensor(m.velocity[frames])
        h_perf = torch.as_tensor(m.performer_heights[m.clip_of_window[window_index]], dtype=torch.float32)
        gamma_a, gamma_b = self._gamma[char_a], self._gamma[char_b]
        h_a, h_b = self._height[char_a], self._height[char_b]
        if skeleton_mix and nc > 1:
            gamma_a, gamma_b = self._mix(rng, gamma_a, gamma_b, np.asarray(char_a == char_b))
            h_a, h_b = _heights(gamma_a), _heights(gamma_b)
        if skeleton_jitter > 0:
            gamma_a, gamma_b = self._jitter(rng, gamma_a, gamma_b, np.asarray(char_a == char_b), skeleton_jitter)
            h_a, h_b = _heights(gamma_a), _heights(gamma_b)

        def scaled(h):
            s = (h / h_perf)[:, None]
            return torch.cat((vel[..., :3] * s[..., None], vel[..., 3:]), dim=-1)

        samples: dict[int, dict[str, np.ndarray]] = {}
        for c in sorted(set(char_a.tolist()) | set(char_b.tolist())):
            ch = self.characters[c]
            names = list(LIMB_NAMES) + list(HAND_JOINTS)
            samples[c] = {name: ch.sample(rng, name, self.vertex_samples) for name in names}
        return Batch(q_A=q, vel_A=scaled(h_a), vel_B=scaled(h_b),
                     gamma_A=gamma_a, gamma_B=gamma_b,
                     phi_A=self._phi[char_a], phi_B=self._phi[char_b], height_A=h_a, height_B=h_b,
                     same=torch.as_tensor(char_a == char_b), char_A=char_a, char_B=char_b,
                     window_index=window_index, samples=samples)
