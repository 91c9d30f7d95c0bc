"""Saving and loading R²ET weights with torch (the layout: :mod:`.weights_format`).

A model file (``.pt``) is a ``torch.save`` of a plain dict holding only tensors and primitive
types, so it loads with ``torch.load(..., weights_only=True)`` (no pickled code runs)::

    {"format": "r2et-blender-model", "format_version": 1,
     "config": R2ETConfig.to_dict(),            # plain JSON-able dict
     "state_dict": {name: tensor},              # network weights (normalisation excluded)
     "normalization": {q_mean, q_std, offset_mean, offset_std, phi_mean: tensor},
     "meta": {...}}                             # JSON-able: training data, licence, timings, ...

:func:`export_numpy` writes the same weights as named float32 arrays in an ``.npz`` (plus the
config as a JSON string) for a torch-free inference backend.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.errors import R2ETError
from .config import R2ETConfig
from .torch_model import R2ET
from .torch_networks import Normalization
from .weights_format import FORMAT, FORMAT_VERSION, NORM_PREFIX, NPZ_FORMAT_VERSION, weights_mismatch

__all__ = ["save_model", "load_model", "export_numpy"]


def _json_clean(meta: Any, what: str) -> Any:
    """``meta`` round-tripped through JSON (so that only primitive types are stored)."""
    try:
        return json.loads(json.dumps(meta, allow_nan=True))
    except (TypeError, ValueError) as exc:
        raise R2ETError(f"{what} must hold only JSON types (str, numbers, bools, lists, dicts): {exc}") from None


def _network_state(model: R2ET) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items() if not k.startswith(NORM_PREFIX)}


def save_model(path, model: R2ET, config: R2ETConfig | None = None, normalization: Normalization | None = None,
               meta: dict | None = None) -> Path:
    """Write ``model`` to ``path`` (atomically: a temporary file is renamed into place).

    ``config`` defaults to ``model.config`` and must equal it; ``normalization`` defaults to
    ``model.normalization``; ``meta`` is any JSON-able dict (training data, licence text, ...).
    """
    path = Path(path)
    config = config or model.config
    if config.to_dict() != model.config.to_dict():
        raise R2ETError("save_model: the config given differs from the model's own config")
    normalization = normalization if normalization is not None else model.normalization
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.to_dict(),
        "state_dict": _network_state(model),
        "normalization": normalization.stats(),
        "meta": _json_clean(meta or {}, "model metadata"),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_model(path, map_location: str | torch.device = "cpu") -> tuple[R2ET, R2ETConfig, dict]:
    """Read a file written by :func:`save_model`. Returns ``(model in eval mode, config, meta)``.

    Raises :class:`R2ETError` with a one-line message when the file is missing, corrupt, of
    another format version, or when its weights do not match its config.
    """
    path = Path(path)
    if not path.is_file():
        raise R2ETError(f"R²ET model file not found: {path}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - anything torch/pickle/zip raises means unreadable
        reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise R2ETError(f"{path.name} is not a readable R²ET model file (corrupt or truncated?): {reason}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise R2ETError(f"{path.name} is not an R²ET model file (no '{FORMAT}' header)")
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise R2ETError(f"{path.name} has R²ET model format version {version!r}; this version of"
                        f" r2et-blender reads version {FORMAT_VERSION} (update r2et-blender or re-export the model)")
    for key in ("config", "state_dict", "normalization"):
        if not isinstance(payload.get(key), dict):
            raise R2ETError(f"{path.name} is damaged: its '{key}' entry is missing")
    try:
        config = R2ETConfig.from_dict(payload["config"])
    except R2ETError as exc:
        raise R2ETError(f"{path.name} has an invalid config: {exc}") from None
    try:
        normalization = Normalization.from_stats(payload["normalization"])
    except (R2ETError, TypeError, ValueError, RuntimeError) as exc:
        raise R2ETError(f"{path.name} has invalid normalisation statistics: {exc}") from None
    model = R2ET(config, normalization)
    state = dict(payload["state_dict"])
    _check_state(path, model, state)
    state.update({NORM_PREFIX + k: v for k, v in normalization.stats().items()})
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # pragma: no cover - _check_state catches the known cases
        raise R2ETError(f"{path.name}: its weights do not match its config ({str(exc).splitlines()[0]})") from None
    meta = payload.get("meta") or {}
    model.to(map_location)
    model.eval()
    return model, config, meta


def _check_state(path: Path, model: R2ET, state: dict) -> None:
    expected = _network_state(model)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state)
                   if not torch.is_tensor(state[k]) or tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        raise R2ETError(weights_mismatch(path.name, missing, unexpected, wrong))


def export_numpy(path_npz, model: R2ET, normalization: Normalization | None = None,
                 config: R2ETConfig | None = None) -> Path:
    """Write every weight as a named float32 array (state-dict names, e.g.
    ``skeleton_module.q_encoder.embed.weight``), the statistics as ``normalization.<name>``,
    the config as a JSON string under ``__config__`` and ``__format_version__``. Loads with
    ``np.load(path, allow_pickle=False)``."""
    path = Path(path_npz)
    config = config or model.config
    normalization = normalization if normalization is not None else model.normalization
    arrays: dict[str, np.ndarray] = {}
    for name, value in _network_state(model).items():
        if not torch.is_floating_point(value):
            raise R2ETError(f"export_numpy: {name} is not a float tensor")
        arrays[name] = value.numpy().astype(np.float32)
    for name, value in normalization.stats().items():
        arrays[NORM_PREFIX + name] = value.numpy().astype(np.float32)
    arrays["__config__"] = np.array(json.dumps(config.to_dict()))
    arrays["__format_version__"] = np.array(NPZ_FORMAT_VERSION, dtype=np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:  # np.savez would append ".npz" to a name without it
        np.savez(fh, **arrays)
    return path
