"""The balance of an R²ET result as data, without Blender: what the panel's sliders, its buttons,
the command line's ``--strength`` / ``--balance`` and the demo's figures all mean.

A balance is the global strength k and, per shape joint (:data:`BALANCE_JOINTS`, the ones the
shape module moves), a mode with its slider: *learned* (t = k · gain · w, the gate's per-frame w
scaled) or *fixed* (t = weight). :func:`arrays` turns one into the per-frame arrays the re-blend
takes (:func:`.blend.blend_factors` via :func:`.blend.balance_weights`); the Blender layer
(:mod:`..blender.balance`) stores the same values on the target's sliders.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import blend, skeleton

__all__ = ["BALANCE_JOINTS", "RANGES", "DEFAULTS", "MODES", "MODE_VALUES", "PRESETS", "preset_values",
           "preset_joints", "clip", "arrays", "read_spec_file"]

BALANCE_JOINTS: tuple[str, ...] = tuple(skeleton.JOINTS[j] for j in blend.BALANCE_JOINTS)
"""The joints with sliders: the ones the shape module can move."""
RANGES = {"strength": (0.0, 1.0), "gain": (0.0, 2.0), "weight": (0.0, 1.0)}
"""Each setting's range (the sliders' min and max; values outside are clipped or refused)."""
DEFAULTS = {"strength": 0.8, "gain": 1.0, "weight": 0.5}
"""Each slider's default (k's is the model's default strength)."""
MODES = ("learned", "fixed")
"""A joint's modes, in the order of their stored values (:data:`MODE_VALUES`)."""
MODE_VALUES = {mode: i for i, mode in enumerate(MODES)}
"""Stored value of each mode (the F-curve value of ``Object.r2et_balance.<joint>.mode``)."""
PRESETS = ("semantics", "shape", "learned")
"""The panel's buttons and ``--balance`` presets: Semantics Only (all fixed, weight 0), Shape
Only (all fixed, weight 1), Reset to Learned (learned, gain 1, the run's strength)."""


def clip(name: str, value) -> float | np.ndarray:
    """``value`` clipped to the range of setting ``name`` (:data:`RANGES`)."""
    lo, hi = RANGES[name]
    return np.clip(value, lo, hi) if isinstance(value, np.ndarray) else float(min(max(float(value), lo), hi))


def preset_values(preset: str, run_strength: float) -> dict:
    """A button's settings: ``strength`` (None: leave k) and ``joints`` = (mode, gain, weight)
    for every balance joint, None where the button leaves a slider alone. ``run_strength``: the
    strength of the run being balanced (Reset to Learned goes back to it). Raises ValueError
    for an unknown preset."""
    if preset == "semantics":
        return {"strength": None, "joints": ("fixed", None, 0.0)}
    if preset == "shape":
        return {"strength": None, "joints": ("fixed", None, 1.0)}
    if preset == "learned":
        return {"strength": clip("strength", run_strength), "joints": ("learned", DEFAULTS["gain"], None)}
    raise ValueError(f"Unknown balance preset '{preset}'; use {', '.join(PRESETS)}")


def preset_joints(preset: str) -> dict[str, tuple[str, float, float]]:
    """A button's per-joint (mode, gain, weight), with the defaults where it leaves a slider
    alone (as on a fresh target)."""
    mode, gain, weight = preset_values(preset, DEFAULTS["strength"])["joints"]
    value = (mode, DEFAULTS["gain"] if gain is None else gain, DEFAULTS["weight"] if weight is None else weight)
    return {name: value for name in BALANCE_JOINTS}


def arrays(num_frames: int, strength: float, joints: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A static balance over a clip: (strength (T,), per-joint weights (T, 22), fixed flags
    (T, 22)) for the re-blend, from k and ``joints`` = {balance joint: (mode, gain, weight)};
    joints left out are learned with gain 1."""
    n = skeleton.NUM_JOINTS
    gain, weight, fixed = np.ones(n), np.ones(n), np.zeros(n, dtype=bool)
    for name, (mode, g, w) in joints.items():
        i = skeleton.JOINT_INDEX[name]
        gain[i], weight[i], fixed[i] = g, w, mode == "fixed"
    t = int(num_frames)
    weights = np.broadcast_to(blend.balance_weights(gain, weight, fixed), (t, n))
    return np.full(t, float(strength)), weights, np.broadcast_to(fixed, (t, n))


def _number(value, what: str, setting: str) -> float:
    lo, hi = RANGES[setting]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number, got {json.dumps(value)}")
    x = float(value)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(f"{what} must be between {lo:g} and {hi:g}, got {value}")
    return x


def read_spec_file(path: Path, prefix: str = "--balance") -> tuple[dict, float | None]:
    """A JSON balance file: {joint: {"mode", "gain", "weight"}, ..., optional "strength"}.
    Returns (joints, strength or None). Joints it leaves out are learned with gain 1; an entry
    without "mode" is fixed when it gives a weight and no gain, else learned. Raises ValueError
    (one line, starting with ``prefix`` and the file's name)."""
    name = f"{prefix} {path.name}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{name}: cannot read it ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{name}: not valid JSON ({exc})".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise ValueError(f"{name}: expected a JSON object mapping joint names to settings")
    joints = preset_joints("learned")
    strength = None
    for key, entry in data.items():
        if key == "strength":
            strength = _number(entry, f"{name}: strength", "strength")
            continue
        if key not in BALANCE_JOINTS:
            raise ValueError(f"{name}: unknown joint '{key}'; the balance joints are {', '.join(BALANCE_JOINTS)}")
        if not isinstance(entry, dict):
            raise ValueError(f"{name}: {key} needs an object like "
                             '{"mode": "fixed", "weight": 0.5} or {"mode": "learned", "gain": 1.0}')
        bad = sorted(set(entry) - {"mode", "gain", "weight"})
        if bad:
            raise ValueError(f"{name}: {key}: unknown setting(s) {', '.join(bad)}; use mode, gain, weight")
        mode = entry.get("mode", "fixed" if "weight" in entry and "gain" not in entry else "learned")
        if mode not in MODE_VALUES:
            raise ValueError(f"{name}: {key}: unknown mode {json.dumps(mode)}; use learned or fixed")
        gain = _number(entry.get("gain", DEFAULTS["gain"]), f"{name}: {key} gain", "gain")
        weight = _number(entry.get("weight", DEFAULTS["weight"]), f"{name}: {key} weight", "weight")
        joints[key] = (mode, gain, weight)
    return joints, strength
