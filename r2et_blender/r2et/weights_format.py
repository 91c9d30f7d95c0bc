"""The R²ET weights files: format versions, the layout of the arrays, and the checks that a
file's arrays fit its config. torch-free (the numpy backend reads ``.npz`` files with it; the
torch loader in :mod:`.model_io` shares the versions and the mismatch message).

Two files carry the same weights:

- ``.pt`` (:func:`.model_io.save_model`): a ``torch.save`` of a plain dict
  ``{"format": FORMAT, "format_version": FORMAT_VERSION, "config", "state_dict",
  "normalization", "meta"}``;
- ``.npz`` (:func:`.model_io.export_numpy`): every weight as a named float32 array (state-dict
  names, torch layout ``(out, in)``), the statistics as ``normalization.<name>``, the config as
  a JSON string under ``__config__`` and :data:`NPZ_FORMAT_VERSION` under
  ``__format_version__``.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..core import skeleton
from ..core.errors import R2ETError
from ..core.semantic_inputs import NUM_INPUTS as NUM_SEMANTIC_INPUTS
from .config import R2ETConfig, input_width

__all__ = ["FORMAT", "FORMAT_VERSION", "NPZ_FORMAT_VERSION", "NORM_PREFIX", "NORM_KEYS", "expected_shapes",
           "read_config", "read_npz", "weights_mismatch", "check_arrays"]

NUM_JOINTS = skeleton.NUM_JOINTS
FORMAT = "r2et-blender-model"
"""The ``format`` entry of a ``.pt`` file."""
FORMAT_VERSION = 1
"""The ``format_version`` of ``.pt`` files this version reads and writes."""
NPZ_FORMAT_VERSION = 1
"""The ``__format_version__`` of ``.npz`` files this version reads and writes."""
NORM_PREFIX = "normalization."
NORM_KEYS = {"q_mean": (NUM_JOINTS, 4), "q_std": (NUM_JOINTS, 4), "offset_mean": (NUM_JOINTS, 3),
             "offset_std": (NUM_JOINTS, 3), "phi_mean": (NUM_JOINTS, 3)}
"""The data statistics every file carries, with their shapes."""

# Config fields a numpy weights file must state (the forward pass's sizes): a file without them is
# not trusted to mean the defaults. Their types and the other fields are R2ETConfig's.
_REQUIRED_FIELDS = ("q_token", "q_width", "q_heads", "q_mlp", "q_layers",
                    "skel_token", "skel_width", "skel_heads", "skel_mlp", "skel_layers",
                    "decoder_hidden", "shape_hidden", "gate_hidden",
                    "dropout", "shape_dropout", "gate_dropout", "strength")


def mlp_layer_indices(n_layers: int, dropout: float) -> list[int]:
    """Indices of the Linear layers in ``model.mlp(...)``'s nn.Sequential."""
    step = 3 if dropout > 0 else 2  # Linear, ReLU(, Dropout)
    return [i * step for i in range(n_layers)]


def expected_shapes(cfg: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """State-dict names and shapes of the network weights of ``R2ET(config)`` (normalisation
    excluded), mirroring the torch module tree."""
    shapes: dict[str, tuple[int, ...]] = {}

    def linear(prefix: str, n_in: int, n_out: int, bias: bool = True) -> None:
        shapes[prefix + ".weight"] = (n_out, n_in)
        if bias:
            shapes[prefix + ".bias"] = (n_out,)

    def encoder(prefix: str, in_dim: int, token: int, width: int, mlp_hidden: int, layers: int) -> None:
        linear(prefix + ".embed", in_dim, token)
        for i in range(layers):
            dim = token if i == 0 else width
            p = f"{prefix}.blocks.{i}"
            linear(p + ".attn.qkv", dim, 3 * dim, bias=False)
            linear(p + ".attn.proj", dim, width)
            shapes[p + ".norm.weight"] = (width,)
            shapes[p + ".norm.bias"] = (width,)
            linear(p + ".mlp.0", width, mlp_hidden)
            linear(p + ".mlp.3", mlp_hidden, width)

    def mlp(prefix: str, sizes: list[int], dropout: float) -> None:
        for k, idx in enumerate(mlp_layer_indices(len(sizes) - 1, dropout)):
            linear(f"{prefix}.{idx}", sizes[k], sizes[k + 1])

    q_in = 4 + (NUM_SEMANTIC_INPUTS if cfg.get("semantic_inputs") else 0)
    encoder("skeleton_module.q_encoder", q_in, cfg["q_token"], cfg["q_width"], cfg["q_mlp"], cfg["q_layers"])
    encoder("skeleton_module.skel_encoder", 3, cfg["skel_token"], cfg["skel_width"], cfg["skel_mlp"],
            cfg["skel_layers"])
    width = cfg["q_width"] + 2 * cfg["skel_width"]
    mlp("skeleton_module.decoder", [width, *cfg["decoder_hidden"], 4], 0.0)
    in_dim = input_width(bool(cfg.get("contact_features")), bool(cfg.get("contact_pull")))
    for name, joints in skeleton.LIMB_JOINTS.items():
        mlp(f"shape_module.limbs.{name}", [in_dim, *cfg["shape_hidden"], 4 * len(joints)],
            cfg["shape_dropout"])
    mlp("gate.net", [in_dim, *cfg["gate_hidden"], NUM_JOINTS], cfg["gate_dropout"])
    return shapes


def read_config(name: str, raw: Any) -> dict[str, Any]:
    """The config of a numpy weights file (``__config__``, a JSON object) as
    :meth:`R2ETConfig.to_dict` gives it: the same schema, types and checks as the ``.pt`` loader
    (fields written before a switch existed take the switch's default, which is the reference's
    behaviour); the network sizes must be present. Raises one-line R2ETErrors naming ``name``."""
    try:
        data = json.loads(str(raw))
    except (TypeError, ValueError) as exc:
        raise R2ETError(f"{name} has an unreadable config (__config__ is not JSON: {exc})") from None
    if not isinstance(data, dict):
        raise R2ETError(f"{name} has an invalid config (__config__ is not a JSON object)")
    missing = [key for key in _REQUIRED_FIELDS if key not in data]
    if missing:
        raise R2ETError(f"{name} has an invalid config: field {missing[0]} is missing")
    try:
        return R2ETConfig.from_dict(data).to_dict()
    except R2ETError as exc:
        raise R2ETError(f"{name} has an invalid config: {exc}") from None


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an .npz (read eagerly, so a truncated member fails here)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, RuntimeError) as exc:
        text = str(exc).strip()
        reason = text.splitlines()[0][:120] if text else type(exc).__name__
        raise R2ETError(f"{path.name} is not a readable R²ET numpy weights file (corrupt or truncated?):"
                        f" {reason}") from None


def weights_mismatch(name: str, missing, unexpected, wrong) -> str:
    """The one-line error for a weights file whose arrays do not fit its config (up to three
    names per kind); the torch loader (:mod:`.model_io`) says it too."""
    parts = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
        if keys:
            more = f" (+{len(keys) - 3} more)" if len(keys) > 3 else ""
            parts.append(f"{label}: {', '.join(keys[:3])}{more}")
    return f"{name}: its weights do not match its config ({'; '.join(parts)})"


def check_arrays(name: str, config: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
              normalization: Mapping[str, np.ndarray]) -> None:
    expected = expected_shapes(config)
    missing = sorted(set(expected) - set(arrays))
    unexpected = sorted(set(arrays) - set(expected))
    wrong = sorted(k for k in set(expected) & set(arrays) if tuple(arrays[k].shape) != expected[k])
    if missing or unexpected or wrong:
        raise R2ETError(weights_mismatch(name, missing, unexpected, wrong))
    nmissing = [k for k in NORM_KEYS if k not in normalization]
    if nmissing:
        raise R2ETError(f"{name} has invalid normalisation statistics: lacks "
                        + ", ".join(NORM_PREFIX + k for k in nmissing))
    for k, shape in NORM_KEYS.items():
        if tuple(normalization[k].shape) != shape:
            raise R2ETError(f"{name} has invalid normalisation statistics: {k} has shape"
                            f" {tuple(normalization[k].shape)}, expected {shape}")
    if not (np.all(normalization["q_std"] > 0) and np.all(normalization["offset_std"] > 0)):
        raise R2ETError(f"{name} has invalid normalisation statistics: standard deviations must be positive")
    bad = next((k for k, v in {**arrays, **normalization}.items() if not np.all(np.isfinite(v))), None)
    if bad is not None:
        raise R2ETError(f"{name} is damaged: {bad} holds non-finite values")
