"""``retarget --strength K --balance SPEC``: the balance sliders of an R²ET result from the command
line, as the add-on sets them.

The run's result is re-blended from its cached intermediates (:func:`.blender.balance.reblend_object`)
and the sliders' values (``Object.r2et_balance``) are stored on the target, so that the keys of a
written .blend and its sliders agree. Every R²ET run stores the values of its own blend.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

@dataclass
class BalanceSpec:
    """What ``--strength`` / ``--balance`` ask for: the sliders' values to re-blend with."""

    label: str
    strength: float | None
    """k; None: the run's own (the model's default, or the method's)."""
    joints: dict | None
    """Balance joint name → (mode, gain, weight); None: the method's own (``--strength`` alone)."""


def parse_balance(balance: str | None, strength: str | None) -> BalanceSpec | None:
    """``--balance`` / ``--strength`` checked (ValueError, one line); None when neither is given."""
    from .core import balance_spec as spec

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
    if balance in spec.PRESETS:
        joints = spec.preset_joints(balance)
        label = balance
    else:
        path = Path(balance)
        if not path.is_file():
            raise ValueError(f"--balance: no such file '{balance}' (use {', '.join(spec.PRESETS)} "
                             "or a JSON file)")
        joints, file_k = spec.read_spec_file(path)
        k = file_k if k is None else k  # --strength wins over the file's
        label = path.name
    if k is not None:
        label += f", strength {k:g}"
    return BalanceSpec(label=label, strength=k, joints=joints)


def method_joints(method_obj) -> dict:
    """The sliders' values of a method's own blend (as ``balance.sync_settings`` sets them)."""
    from .core import balance_spec as spec
    from .core import blend, skeleton

    weights, fixed = blend.blend_coefficients(getattr(method_obj, "joint_weights", None),
                                              getattr(method_obj, "joint_modes", None))
    out = {}
    for name in spec.BALANCE_JOINTS:
        j = skeleton.JOINT_INDEX[name]
        if fixed[j]:
            out[name] = ("fixed", spec.DEFAULTS["gain"], spec.clip("weight", weights[j]))
        else:
            out[name] = ("learned", spec.clip("gain", weights[j]), spec.DEFAULTS["weight"])
    return out


def balance_settings(cache, strength: float, joints: dict):
    """Slider values for a whole clip as ``balance.Settings`` (for ``balance.reblend_object``),
    without the add-on's registered properties."""
    from .blender import balance

    return balance.static_settings(cache.num_frames, strength, joints)


def store_balance_settings(obj, strength: float, joints: dict) -> None:
    """Write ``Object.r2et_balance`` (strength, per joint mode / gain / weight) into the object's
    storage of add-on properties, whether or not the add-on is registered in this process (it is
    not with ``python -m r2et_blender``): the sliders show these values once the .blend is opened
    with the add-on. Raw storage, so no slider's update callback re-blends meanwhile."""
    from .blender import balance
    from .core import balance_spec as spec

    values = {"strength": float(strength), "status": ""}
    for name, (mode, gain, weight) in joints.items():
        values[name] = {"mode": spec.MODE_VALUES[mode], "gain": float(gain), "weight": float(weight)}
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
