"""Balancing sliders (paper Fig. 8): re-blend a written R²ET result from its cached intermediates
and rewrite only the rotation keys of the bones the blend moves, without running the networks.

- **Cache.** After an R²ET run, :func:`store_result` (called by ``pipeline.retarget_objects``)
  keeps what a re-blend needs in an ID property ``r2et_balance_cache`` of the result action, so
  it is saved in the .blend and travels with the action: ``q_sem``, ``q_shape`` (T, 22, 4),
  ``w`` (T, 22) and the root positions as float32 arrays, the part of the target's rig that
  poses the rewritten bones (:func:`..core.blend.sub_rig`), extra-bone rotations inside that
  part, the rewritten bones' rotation modes, the key frames (first frame, step) and the run's
  strength. Every result action also gets ``r2et_method`` (so a Copy result can say so).
- **Settings** live on the target armature object (``Object.r2et_balance``, see
  ``properties.py``): strength k and, for each of the 10 joints the shape module moves, a mode
  (learned: t = k·gain·w; fixed: t = weight), a gain and a fixed weight. They are saved in the
  .blend and animatable. After a run they are set to the settings the new result was blended
  with, so the sliders describe the keys that are shown.
- **Animated settings.** Keying a slider puts its F-curve where Blender puts every key of the
  object: the object's current action (the result action, slot of the object). A re-blend reads
  the F-curves of ``r2et_balance.*`` from that channelbag and evaluates them at every key's
  frame (:func:`..core.blend.blend_numpy_per_frame`); settings without an F-curve use their value.
  No drivers. The balance keys thus belong to one result action; a new run starts un-animated.
  Editing those keys triggers nothing: press *Re-blend* (``r2et.balance``, preset ``current``) afterwards.
- **Re-blend.** Moving a slider (update callback) or a button re-blends the cached
  intermediates (:mod:`..core.blend`) and rewrites, in the target's *current* action only (the
  one holding the cache), the rotation F-curves of the bones :func:`..core.blend.bones_moved_by`
  names, and of those only the curves whose keys change (:mod:`.balance_keys`; the buttons
  rewrite them all). The source action and the target's previous actions are never touched.
  Everything is computed before the first key changes, so an error leaves the scene as it was.
"""
from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core import balance_spec as spec
from ..core import blend as blend_mod
from ..core import skeleton
from ..core.errors import R2ETError
from ..core.bone_names import normalize_name
from ..core.types import RetargetResult, Rig
from . import balance_keys

CACHE_KEY = balance_keys.CACHE_KEY
"""ID property of a result action holding the re-blend cache."""
METHOD_KEY = "r2et_method"
"""ID property of every result action: the method that made it."""
CACHE_VERSION = 1
PROP = "r2et_balance"
"""Name of the settings on ``bpy.types.Object`` (and the first part of their F-curve paths)."""

BALANCE_JOINTS = spec.BALANCE_JOINTS

_PART = {"Shoulder": "Shoulder", "Arm": "Upper Arm", "ForeArm": "Forearm", "UpLeg": "Thigh", "Leg": "Shin"}
PANEL_LIMBS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = tuple(
    (group.replace("_", " ").title(),
     tuple((skeleton.JOINTS[j], _PART[skeleton.JOINTS[j].replace("Left", "", 1).replace("Right", "", 1)])
           for j in joints))
    for group, joints in skeleton.LIMB_JOINTS.items())
"""(limb label, ((joint, label), ...)) for the panel: left arm, right arm, left leg, right leg."""

MODES = (("learned", "Learned", "t = k · gain · w: the network's gate, scaled", 0),
         ("fixed", "Fixed", "t = weight: a constant mix, whatever the gate says", 1))
"""Items of each joint's mode (F-curve value 0 = learned, 1 = fixed)."""

_RANGES = spec.RANGES

_suppress = 0
"""While > 0, update callbacks do nothing (settings changed in bulk by this module)."""


@contextlib.contextmanager
def _quiet():
    global _suppress
    _suppress += 1
    try:
        yield
    finally:
        _suppress -= 1


# ============================================================================ cache


@dataclass
class Cache:
    """A result action's cached intermediates, decoded (float64)."""

    action: str
    method: str
    strength: float
    frames: np.ndarray
    """(T,) scene frame of each key."""
    q_sem: np.ndarray
    q_shape: np.ndarray
    w: np.ndarray
    root_positions: np.ndarray
    rig: Rig
    """The part of the target's rig that poses the rewritten bones."""
    bones: list[int]
    """Indices (in :attr:`rig`) of the bones whose rotation keys a re-blend rewrites."""
    rotation_modes: list[str]
    extra_rotations: dict[str, np.ndarray]

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def info(self) -> dict:
        """The cached intermediates in a result's ``info`` form (for :func:`..core.blend.reblend`)."""
        return {"q_sem": self.q_sem, "q_shape": self.q_shape, "w": self.w, "strength": self.strength}


def has_intermediates(result: RetargetResult) -> bool:
    return all(k in result.info for k in ("q_sem", "q_shape", "w"))


def _f32(x) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.float32).ravel())


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())


def build_cache(target_obj, rig: Rig, result: RetargetResult, *, frame_start: float, scene_fps: float) -> dict:
    """The ID property group (a dict) of a written R²ET ``result``: see the module docstring."""
    t = result.num_frames
    moved = blend_mod.bones_moved_by(rig)
    keep = blend_mod.bone_closure(rig, moved)
    sub = blend_mod.sub_rig(rig, keep)
    index = {b: i for i, b in enumerate(keep)}
    bones = [index[b] for b in moved]
    modes = [target_obj.pose.bones[rig.bone_names[b]].rotation_mode for b in moved]
    mapped = set(int(b) for b in sub.joint_bones if b >= 0)
    extras = [(i, normalize_name(n)) for i, n in enumerate(sub.bone_names)
              if i not in mapped and normalize_name(n) in result.extra_rotations]
    meta = {
        "version": CACHE_VERSION, "method": result.method, "strength": float(result.info.get("strength", 0.8)),
        "frames": t, "fps": float(result.fps), "frame_start": float(frame_start),
        "frame_step": float(scene_fps) / float(result.fps),
        "rig": {"name": sub.name, "bone_names": sub.bone_names, "parents": sub.parents.tolist(),
                "joint_bones": sub.joint_bones.tolist(), "mapping": sub.mapping, "preset": sub.preset,
                "reference": sub.reference,
                "connected": None if sub.connected is None else sub.connected.astype(bool).tolist()},
        "bones": bones, "rotation_modes": modes, "extras": [key for _, key in extras],
    }
    group = {
        "meta": json.dumps(meta),
        "q_sem": _f32(result.info["q_sem"]), "q_shape": _f32(result.info["q_shape"]), "w": _f32(result.info["w"]),
        "root_positions": _f32(result.root_positions),
        "rest_rotations": _f64(sub.rest_rotations), "rest_heads": _f64(sub.rest_heads),
        "rest_matrices": _f64(sub.rest_matrices), "world_from_armature": _f64(sub.world_from_armature),
        "alignment": _f64(sub.alignment), "tpose_offsets": _f64(sub.tpose_offsets),
        "tpose_positions": _f64(sub.tpose_positions),
    }
    for k, (_, key) in enumerate(extras):
        group[f"extra_{k}"] = _f32(result.extra_rotations[key])
    return group


def _array(group, key: str, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(group[key], dtype=np.float64)  # a copy: never a view into Blender's memory
    return a.reshape(shape)


def load_cache(action) -> Cache:
    """Decode ``action``'s balance cache. Raises R2ETError (one line) when it has none (a Copy
    result, an action not made by R²ET) or it cannot be read."""
    if action is None:
        raise R2ETError("There is no action to balance")
    group = action.get(CACHE_KEY)
    if group is None:
        method = action.get(METHOD_KEY)
        if method:
            raise R2ETError(f"'{action.name}' is a {_method_label(method)} result: it holds no R²ET intermediates to "
                            "balance; retarget with R²ET to use the balance sliders")
        raise R2ETError(f"'{action.name}' was not made by R²ET: it holds no intermediates to balance")
    try:
        meta = json.loads(group["meta"])
        if meta.get("version") != CACHE_VERSION:
            raise R2ETError(f"The balance cache of '{action.name}' is from another version of the add-on; "
                            "retarget again to balance it")
        t, r = int(meta["frames"]), meta["rig"]
        nb = len(r["bone_names"])
        rig = Rig(name=r["name"], bone_names=list(r["bone_names"]), parents=np.asarray(r["parents"], dtype=np.int64),
                  rest_rotations=_array(group, "rest_rotations", (nb, 4)),
                  rest_heads=_array(group, "rest_heads", (nb, 3)),
                  rest_matrices=_array(group, "rest_matrices", (nb, 4, 4)),
                  world_from_armature=_array(group, "world_from_armature", (4, 4)),
                  joint_bones=np.asarray(r["joint_bones"], dtype=np.int64),
                  alignment=_array(group, "alignment", (nb, 4)),
                  tpose_offsets=_array(group, "tpose_offsets", (skeleton.NUM_JOINTS, 3)),
                  connected=None if r["connected"] is None else np.asarray(r["connected"], dtype=bool),
                  tpose_positions=_array(group, "tpose_positions", (skeleton.NUM_JOINTS, 3)),
                  mapping=dict(r["mapping"]), preset=r["preset"], reference=r["reference"])
        j = skeleton.NUM_JOINTS
        return Cache(
            action=action.name, method=meta["method"], strength=float(meta["strength"]),
            frames=meta["frame_start"] + np.arange(t) * meta["frame_step"],
            q_sem=_array(group, "q_sem", (t, j, 4)), q_shape=_array(group, "q_shape", (t, j, 4)),
            w=_array(group, "w", (t, j)), root_positions=_array(group, "root_positions", (t, 3)), rig=rig,
            bones=[int(b) for b in meta["bones"]], rotation_modes=list(meta["rotation_modes"]),
            extra_rotations={key: _array(group, f"extra_{k}", (t, 4)) for k, key in enumerate(meta["extras"])},
        )
    except R2ETError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise R2ETError(f"The balance cache of '{action.name}' is damaged ({type(exc).__name__}: {exc}); "
                        "retarget again to balance it") from None


def _method_label(method: str) -> str:
    return {"copy": "Copy", "copy_raw_root": "Copy (raw root)"}.get(method, method)


def store_result(target_obj, action, rig: Rig, result: RetargetResult, *, frame_start: float,
                 scene_fps: float) -> str:
    """After a run wrote ``result`` as ``action`` on ``target_obj``: mark the action with its
    method and, for an R²ET result, store the balance cache and set the target's balance
    settings to the ones the result was blended with. Returns a note for the report ("" when
    all went well); never raises (the run itself has succeeded)."""
    try:
        action[METHOD_KEY] = result.method
        if CACHE_KEY in action:
            del action[CACHE_KEY]
        if not has_intermediates(result) or result.num_frames == 0:
            return ""
        action[CACHE_KEY] = build_cache(target_obj, rig, result, frame_start=frame_start, scene_fps=scene_fps)
        sync_settings(target_obj, result.info)
    except Exception as exc:  # noqa: BLE001  (the retarget is done; only the sliders are lost)
        if CACHE_KEY in action:
            del action[CACHE_KEY]
        return f"balance sliders unavailable ({type(exc).__name__}: {exc})".splitlines()[0]
    return ""


# ============================================================================ settings


def settings_of(obj):
    """The balance settings of an object, or None when the add-on's properties are not registered
    (e.g. the package used from the command line)."""
    return getattr(obj, PROP, None)


def sync_settings(obj, info: dict) -> None:
    """Set ``obj``'s balance settings to a result's blend settings (its ``info``) without
    re-blending."""
    settings = settings_of(obj)
    if settings is None:
        return
    weights, fixed = blend_mod.blend_coefficients(info.get("joint_weights"), info.get("joint_modes"))
    with _quiet():
        settings.strength = spec.clip("strength", info.get("strength", spec.DEFAULTS["strength"]))
        for name in BALANCE_JOINTS:
            j = skeleton.JOINT_INDEX[name]
            js = getattr(settings, name)
            if fixed[j]:
                js.mode, js.weight, js.gain = "fixed", float(np.clip(weights[j], 0.0, 1.0)), 1.0
            else:
                js.mode, js.gain = "learned", float(np.clip(weights[j], *_RANGES["gain"]))
        settings.status = ""


@dataclass
class Settings:
    """Blend settings over a clip: strength (T,), per-joint weights (T, 22), fixed flags (T, 22)."""

    strength: np.ndarray
    weights: np.ndarray
    fixed: np.ndarray
    animated: list[str]
    """Data paths of the settings that have F-curves."""


def _balance_fcurves(channelbag) -> dict:
    prefix = PROP + "."
    return {fc.data_path: fc for fc in channelbag.fcurves if fc.data_path.startswith(prefix)}


def read_settings(obj, cache: Cache, channelbag) -> Settings:
    """``obj``'s balance settings at every key of the cache: an animated setting (an unmuted
    F-curve in ``channelbag``) is evaluated per frame, the others are constant."""
    settings = settings_of(obj)
    if settings is None:
        raise R2ETError("The R²ET balance settings are not available (enable the add-on)")
    t = cache.num_frames
    animated = []

    def value(path: str, static: float, lo: float, hi: float) -> np.ndarray | float:
        fc = channelbag.fcurves.find(path)  # a look-up: scanning every curve's path is slower
        if fc is None or fc.mute:
            return static
        animated.append(path)
        return np.clip(np.fromiter((fc.evaluate(f) for f in cache.frames), dtype=np.float64, count=t), lo, hi)

    strength = np.broadcast_to(value(f"{PROP}.strength", settings.strength, *_RANGES["strength"]), (t,))
    gain = np.ones((t, skeleton.NUM_JOINTS))
    weight = np.ones((t, skeleton.NUM_JOINTS))
    fixed = np.zeros((t, skeleton.NUM_JOINTS), dtype=bool)
    for name in BALANCE_JOINTS:
        j, js, base = skeleton.JOINT_INDEX[name], getattr(settings, name), f"{PROP}.{name}"
        gain[:, j] = value(f"{base}.gain", js.gain, *_RANGES["gain"])
        weight[:, j] = value(f"{base}.weight", js.weight, *_RANGES["weight"])
        fixed[:, j] = np.asarray(value(f"{base}.mode", 1.0 if js.mode == "fixed" else 0.0, 0.0, 1.0)) >= 0.5
    return Settings(strength=np.array(strength), weights=blend_mod.balance_weights(gain, weight, fixed),
                    fixed=fixed, animated=animated)


PRESETS = spec.PRESETS


def static_settings(num_frames: int, strength: float, joints: dict) -> Settings:
    """Un-animated settings over a clip: k and {balance joint: (mode, gain, weight)}
    (:func:`..core.balance_spec.arrays`; joints left out are learned with gain 1)."""
    k, weights, fixed = spec.arrays(num_frames, strength, joints)
    return Settings(strength=k, weights=weights, fixed=fixed, animated=[])


def preset_values(preset: str, cache: Cache) -> dict:
    """Static values of a button's settings (:func:`..core.balance_spec.preset_values`); raises
    R2ETError for an unknown preset."""
    try:
        return spec.preset_values(preset, cache.strength)
    except ValueError as exc:
        raise R2ETError(str(exc)) from None


def _static_settings(obj, cache: Cache, values: dict) -> Settings:
    """The settings ``values`` (a preset) would give, un-animated (current values where None)."""
    settings = settings_of(obj)
    k = values["strength"] if values["strength"] is not None else settings.strength
    mode, g, wt = values["joints"]
    joints = {}
    for name in BALANCE_JOINTS:
        js = getattr(settings, name)
        joints[name] = (js.mode if mode is None else mode, js.gain if g is None else g, js.weight if wt is None else wt)
    return static_settings(cache.num_frames, k, joints)


# ============================================================================ re-blend


@dataclass
class ReblendReport:
    action: str
    bones: int
    keys: int
    frames: int
    animated: list[str]
    seconds: float
    curves: int = 0
    """F-curves rewritten (those whose keys changed, or all with ``force``); ``keys``: their keys."""

    def summary(self) -> str:
        anim = f"; {len(self.animated)} animated setting(s)" if self.animated else ""
        return (f"Re-blended '{self.action}': {self.bones} bones, {self.frames} frames, {self.keys} keys "
                f"rewritten ({self.curves} F-curves) in {self.seconds * 1000:.0f} ms{anim}")


def _result_action(obj):
    """(action, slot, channelbag) of ``obj``'s current action; R2ETError when it cannot be balanced."""
    if obj is None or obj.type != "ARMATURE":
        raise R2ETError("Choose a target armature to balance")
    if obj.library is not None:
        raise R2ETError(f"'{obj.name}' is linked from a library; make it local to balance its action")
    ad = obj.animation_data
    action = ad.action if ad is not None else None
    if action is None:
        raise R2ETError(f"'{obj.name}' has no action to balance; retarget onto it with R²ET first")
    if action.library is not None:
        raise R2ETError(f"The action '{action.name}' is linked from a library; make it local to balance it")
    slot = ad.action_slot
    channelbag = anim_utils.action_get_channelbag_for_slot(action, slot) if slot is not None else None
    if channelbag is None:
        raise R2ETError(f"'{obj.name}' has no keys in its action '{action.name}' (no slot assigned)")
    return action, slot, channelbag


def reblend_object(obj, settings: Settings | None = None, *, force: bool = False,
                   defer_handles: bool = False) -> ReblendReport:
    """Re-blend ``obj``'s current result action with its balance settings (or ``settings``) and
    rewrite the rotation keys of the bones the blend moves: the curves whose keys change, or all
    of them with ``force`` (:mod:`.balance_keys`; ``defer_handles``: their handles once the
    slider rests). Raises R2ETError (one line), with nothing changed."""
    t0 = time.perf_counter()
    action, _, channelbag = _result_action(obj)
    cache = load_cache(action)
    if settings is None:
        settings = read_settings(obj, cache, channelbag)
    p = balance_keys.plan(obj, cache, channelbag, settings, balance_keys.cache_identity(action, cache))
    keys, curves = balance_keys.write(obj, p, action[CACHE_KEY], force=force, defer_handles=defer_handles)
    return ReblendReport(action=action.name, bones=len(cache.bones), keys=keys, frames=cache.num_frames,
                         animated=settings.animated, seconds=time.perf_counter() - t0, curves=curves)


def apply_preset(obj, preset: str) -> tuple[ReblendReport, int]:
    """A button: set every balance setting of ``obj`` to ``preset`` (:data:`PRESETS`) for the
    whole clip (removing the keys of animated balance settings in the current action) and
    re-blend. Returns (report, number of balance F-curves removed)."""
    t0 = time.perf_counter()
    action, _, channelbag = _result_action(obj)
    cache = load_cache(action)
    values = preset_values(preset, cache)
    settings_of_obj = settings_of(obj)
    if settings_of_obj is None:
        raise R2ETError("The R²ET balance settings are not available (enable the add-on)")
    settings = _static_settings(obj, cache, values)
    p = balance_keys.plan(obj, cache, channelbag, settings,  # everything computed before anything changes
                          balance_keys.cache_identity(action, cache))
    removed = 0
    with _quiet():
        for fc in list(_balance_fcurves(channelbag).values()):
            channelbag.fcurves.remove(fc)
            removed += 1
        if values["strength"] is not None:
            settings_of_obj.strength = values["strength"]
        mode, g, wt = values["joints"]
        for name in BALANCE_JOINTS:
            js = getattr(settings_of_obj, name)
            js.mode = mode
            if g is not None:
                js.gain = g
            if wt is not None:
                js.weight = wt
        settings_of_obj.status = ""
    keys, curves = balance_keys.write(obj, p, action[CACHE_KEY], force=True)
    return ReblendReport(action=action.name, bones=len(cache.bones), keys=keys, frames=cache.num_frames,
                         animated=[], seconds=time.perf_counter() - t0, curves=curves), removed


def on_setting_changed(group, _context) -> None:
    """Update callback of every balance setting: re-blend the object's current result action.
    Never raises; a problem is kept in the settings' ``status`` (shown in the panel)."""
    if _suppress:
        return
    obj = getattr(group, "id_data", None)
    settings = settings_of(obj) if isinstance(obj, bpy.types.Object) else None
    if settings is None:
        return
    try:
        reblend_object(obj, defer_handles=True)  # a slider: handles once it rests
        message = ""
    except R2ETError as exc:
        message = str(exc)
    except Exception as exc:  # noqa: BLE001  (never raise from an update callback)
        message = f"Re-blend failed: {type(exc).__name__}: {exc}".splitlines()[0]
        print(f"R²ET balance: {message}")
    if settings.status != message:
        with _quiet():
            settings.status = message


# ============================================================================ panel / operators


def target_for(context, name: str = ""):
    """The armature to balance: ``name``, else the panel's target, else the active armature."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise R2ETError(f"No object named '{name}'")
        return obj
    settings = getattr(context.scene, "r2et", None)
    obj = settings.target if settings is not None else None
    if obj is None:
        active = context.view_layer.objects.active if context.view_layer else None
        obj = active if active is not None and active.type == "ARMATURE" else None
    if obj is None:
        raise R2ETError("Choose a target armature in the R²ET panel (or make it the active object)")
    return obj


def panel_state(obj) -> tuple[bool, str]:
    """(whether ``obj``'s current action can be balanced, else a one-line reason) without
    decoding the cache (cheap enough for drawing)."""
    if obj is None or obj.type != "ARMATURE":
        return False, "Choose a target armature above"
    ad = obj.animation_data
    action = ad.action if ad is not None else None
    if action is None:
        return False, f"'{obj.name}' has no action; retarget onto it with R²ET"
    if CACHE_KEY in action:
        return True, f"'{action.name}' ({_method_label(str(action.get(METHOD_KEY, 'r2et')))})"
    method = action.get(METHOD_KEY)
    if method:
        return False, f"'{action.name}' is a {_method_label(method)} result: no R²ET intermediates to balance"
    return False, f"'{action.name}' was not made by R²ET: nothing to balance"


def animated_paths(obj) -> list[str]:
    """Data paths of ``obj``'s balance settings with F-curves in its current action."""
    try:
        _, _, channelbag = _result_action(obj)
    except R2ETError:
        return []
    return sorted(_balance_fcurves(channelbag))


def run_operator(op, context, preset: str | None) -> set:
    """Body of the balance operators: ``preset`` (a button) or None (Re-blend with the current
    settings and their keys). One line via ``op.report``; nothing changes on error."""
    try:
        obj = target_for(context, op.target)
        if preset is None:
            report, removed = reblend_object(obj, force=True), 0
        else:
            report, removed = apply_preset(obj, preset)
    except R2ETError as exc:
        op.report({"ERROR"}, str(exc))
        return {"CANCELLED"}
    settings = settings_of(obj)
    if settings is not None and settings.status:
        with _quiet():
            settings.status = ""
    extra = f"; removed the keys of {removed} animated balance setting(s)" if removed else ""
    op.report({"INFO"}, report.summary() + extra)
    return {"FINISHED"}


class TargetProp:
    """Operator argument shared by the balance operators (empty = the panel's target)."""

    target: bpy.props.StringProperty(name="Target", default="", options={"SKIP_SAVE"},
                                     description="Armature to balance (default: the panel's target, "
                                                 "else the active armature)")
