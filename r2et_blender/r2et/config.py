"""The R²ET configuration: the sizes and switches of the networks, their presets, and the facts
both backends derive from it (joint order of the shape module, input widths). torch-free, so the
numpy backend, the weights format and the command line read it without PyTorch.

The discriminator's sizes (``window``, ``disc_*``) stay here although only training uses them:
they are part of every weights file's config (see :mod:`.weights_format`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

from ..core import skeleton
from ..core.contact_features import NUM_FEATURES as NUM_CONTACT_FEATURES
from ..core.contact_pull import NUM_INPUTS as NUM_PULL_INPUTS
from ..core.config_values import config_fields
from ..core.errors import R2ETError

__all__ = ["R2ETConfig", "PRESETS", "preset_config", "SKELETON_RESIDUALS", "SHAPE_JOINT_ORDER", "input_width"]

NUM_JOINTS = skeleton.NUM_JOINTS

SHAPE_JOINT_ORDER: tuple[int, ...] = tuple(j for limb in skeleton.LIMB_JOINTS.values() for j in limb)
"""Joints adjusted by ΔF_g, in the order of the limb MLPs' outputs (left arm, right arm, left leg,
right leg): (14, 15, 16, 18, 19, 20, 6, 7, 10, 11)."""

SKELETON_RESIDUALS = ("data_mean", "identity")
"""Values of :attr:`R2ETConfig.skeleton_residual`."""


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
        return cls(**config_fields(cls, data, "R²ET config"))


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


def input_width(contact_features: bool, contact_pull: bool) -> int:
    """Per-frame input width of ΔF_g's limb MLPs and of F_w: 22 × 10, plus the contact features
    when the config has them, plus the contact pull inputs when it has those."""
    return (NUM_JOINTS * 10 + (NUM_CONTACT_FEATURES if contact_features else 0)
            + (NUM_PULL_INPUTS if contact_pull else 0))


BLOCK_FRAMES = 256
"""ΔF_s runs its per-frame part (the joint tokens) on at most this many frames at a time, on
either backend: the tokens of 256 frames stay in the cache between the layers (about a fifth
faster than one pass over 1,000 frames here, ``perf/network_throughput.py``). Frames are
independent, so the numbers are those of one pass."""
