"""``retarget --strength K --balance SPEC``: the balance sliders of an R²ET result from the command
line, as the add-on sets them.

The run's result is re-blended from its cached intermediates (:func:`.blender.balance.reblend_object`)
and the sliders' values (``Object.r2et_balance``) are stored on the target, so that the keys of a
written .blend and its sliders agree. Every R²ET run stores the values of its own blend.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

BALANCE_PRESETS = ("semantics", "shape", "learned")
"""``--balance`` presets: the balance panel's buttons Semantics Only, Shape Only, Reset to Learned."""
MODE_VALUES = {"learned": 0, "fixed": 1}
"""Stored value of each balance mode (the items of ``Object.r2et_balance.<joint>.mode``)."""
DEFAULT_FIXED_WEIGHT = 0.5
"""The fixed-weight slider's default (kept where a setting leaves the weight alone)."""
_GAIN_RANGE, _WEIGHT_RANGE = (0.0, 2.0), (0.0, 1.0)


@dataclass
class BalanceSpec:
    """What ``--strength`` / ``--balance`` ask for: the sliders' values to re-blend with."""

    label: str
    strength: float | None
    """k; None: the run's own (the model's default, or the method's)."""
    joints: dict | None
    """Balance joint name → (mode, gain, weight); None: the method's own (``--strength`` alone)."""


def balance_joints() -> tuple[str, ...]:
    """The joints with balance sliders: the ones the shape module moves."""
    from .core import skeleton

    return tuple(skeleton.JOINTS[j] for j in skeleton.SHAPE_JOINTS)


def _number(value, what: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number, got {json.dumps(value)}")
    x = float(value)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(f"{what} must be between {lo:g} and {hi:g}, got {value}")
    return x


def _balance_file(path: Path) -> tuple[dict, float | None]:
    """A JSON balance file: {joint: {"mode", "gain", "weight"}, ..., optional "strength"}. Joints
    it leaves out are learned with gain 1; an entry without "mode" is fixed when it gives a
    weight and no gain, else learned."""
    name = path.name
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"--balance {name}: cannot read it ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"--balance {name}: not valid JSON ({exc})".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise ValueError(f"--balance {name}: expected a JSON object mapping joint names to settings")
    names = balance_joints()
    joints = {j: ("learned", 1.0, DEFAULT_FIXED_WEIGHT) for j in names}
    strength = None
    for key, entry in data.items():
        if key == "strength":
            strength = _number(entry, f"--balance {name}: strength", 0.0, 1.0)
            continue
        if key not in names:
            raise ValueError(f"--balance {name}: unknown joint '{key}'; the balance joints are {', '.join(names)}")
        if not isinstance(entry, dict):
            raise ValueError(f"--balance {name}: {key} needs an object like "
                             '{"mode": "fixed", "weight": 0.5} or {"mode": "learned", "gain": 1.0}')
        bad = sorted(set(entry) - {"mode", "gain", "weight"})
        if bad:
            raise ValueError(f"--balance {name}: {key}: unknown setting(s) {', '.join(bad)}; use mode, gain, weight")
        mode = entry.get("mode", "fixed" if "weight" in entry and "gain" not in entry else "learned")
        if mode not in MODE_VALUES:
            raise ValueError(f"--balance {name}: {key}: unknown mode {json.dumps(mode)}; use learned or fixed")
        gain = _number(entry.get("gain", 1.0), f"--balance {name}: {key} gain", *_GAIN_RANGE)
        weight = _number(entry.get("weight", DEFAULT_FIXED_WEIGHT), f"--balance {name}: {key} weight",
                         *_WEIGHT_RANGE)
        joints[key] = (mode, gain, weight)
    return joints, strength


def parse_balance(balance: str | None, strength: str | None) -> BalanceSpec | None:
    """``--balance`` / ``--strength`` checked (ValueError, one line); None when neither is given."""
    if balance is None and strength is None:
        return None
    k = None
    if strength is not None:
        try:
            k = float(strength)
        except ValueError:
            raise ValueError(f"--strength must be a number between 0 and 1, got '{strength}'") from None
        if not (math.isfinite(k) and 0.0 <= k <= 1.0):
            raise ValueError(f"--strength must be between 0 and 1, got {strength}")
    if balance is None:
        return BalanceSpec(label=f"strength {k:g}", strength=k, joints=None)
    names = balance_joints()
    if balance in BALANCE_PRESETS:
        joints = {j: {"semantics": ("fixed", 1.0, 0.0), "shape": ("fixed", 1.0, 1.0),
                      "learned": ("learned", 1.0, DEFAULT_FIXED_WEIGHT)}[balance] for j in names}
        label = balance
    else:
        path = Path(balance)
        if not path.is_file():
            raise ValueError(f"--balance: no such file '{balance}' (use {', '.join(BALANCE_PRESETS)} "
                             "or a JSON file)")
        joints, file_k = _balance_file(path)
        k = file_k if k is None else k  # --strength wins over the file's
        label = path.name
    if k is not None:
        label += f", strength {k:g}"
    return BalanceSpec(label=label, strength=k, joints=joints)


def method_joints(method_obj) -> dict:
    """The sliders' values of a method's own blend (as ``balance.sync_settings`` sets them)."""
    from .core import blend, skeleton

    weights, fixed = blend.blend_coefficients(getattr(method_obj, "joint_weights", None),
                                              getattr(method_obj, "joint_modes", None))
    out = {}
    for name in balance_joints():
        j = skeleton.JOINT_INDEX[name]
        if fixed[j]:
            out[name] = ("fixed", 1.0, float(min(max(weights[j], 0.0), 1.0)))
        else:
            out[name] = ("learned", float(min(max(weights[j], _GAIN_RANGE[0]), _GAIN_RANGE[1])),
                         DEFAULT_FIXED_WEIGHT)
    return out


def balance_settings(cache, strength: float, joints: dict):
    """Slider values for a whole clip as ``balance.Settings`` (for ``balance.reblend_object``),
    without the add-on's registered properties."""
    import numpy as np

    from .blender import balance
    from .core import blend, skeleton

    n, t = skeleton.NUM_JOINTS, cache.num_frames
    gain, weight, fixed = np.ones(n), np.ones(n), np.zeros(n, dtype=bool)
    for name, (mode, g, w) in joints.items():
        i = skeleton.JOINT_INDEX[name]
        gain[i], weight[i], fixed[i] = g, w, mode == "fixed"
    weights = np.broadcast_to(blend.balance_weights(gain, weight, fixed), (t, n))
    return balance.Settings(strength=np.full(t, float(strength)), weights=weights,
                            fixed=np.broadcast_to(fixed, (t, n)), animated=[])


def store_balance_settings(obj, strength: float, joints: dict) -> None:
    """Write ``Object.r2et_balance`` (strength, per joint mode / gain / weight) into the object's
    storage of add-on properties, whether or not the add-on is registered in this process (it is
    not with ``python -m r2et_blender``): the sliders show these values once the .blend is opened
    with the add-on. Raw storage, so no slider's update callback re-blends meanwhile."""
    from .blender import balance

    values = {"strength": float(strength), "status": ""}
    for name, (mode, gain, weight) in joints.items():
        values[name] = {"mode": MODE_VALUES[mode], "gain": float(gain), "weight": float(weight)}
    _update_group(obj.bl_system_properties_get(do_create=True), balance.PROP, values)


def _update_group(parent, key: str, values: dict) -> None:
    """``parent[key]`` updated with ``values`` (nested dicts: groups); an existing group (the
    registered property's) is updated in place, since it cannot be replaced."""
    if key not in parent:
        parent[key] = {}
    group = parent[key]
    for k, v in values.items():
        if isinstance(v, dict):
            _update_group(group, k, v)
        else:
            group[k] = v


def apply_balance(target_obj, spec: BalanceSpec | None, method_obj) -> None:
    """After an R²ET run onto ``target_obj``: re-blend its result action with ``spec`` (the
    add-on's re-blend, :func:`.blender.balance.reblend_object`) and store the sliders' values
    the keys now have. ``spec`` None: the run's own blend, stored only."""
    from .blender import balance

    action = target_obj.animation_data.action if target_obj.animation_data else None
    if spec is None and (action is None or balance.CACHE_KEY not in action):
        return  # no sliders for this result (the run's report says why); nothing was asked
    cache = balance.load_cache(action)
    strength = cache.strength if spec is None or spec.strength is None else spec.strength
    joints = method_joints(method_obj) if spec is None or spec.joints is None else spec.joints
    if spec is not None:
        balance.reblend_object(target_obj, balance_settings(cache, strength, joints))
    store_balance_settings(target_obj, strength, joints)
