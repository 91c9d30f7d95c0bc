"""The key rewrite of a re-blend (:mod:`.balance`): blend and pose the cached intermediates into
the rotation keys of the bones the blend moves, then write the F-curves whose keys change.

Writing is what a re-blend spends most on: Blender sets keyframe points one at a time behind
``foreach_set`` (no contiguous buffer) and ``FCurve.update()`` recalculates every handle. A
slider usually changes one joint, so only a few of the curves get new keys. To know which
without reading the keys back (as slow as writing them), each rewrite records a CRC-32 of
every curve's float32 ``co`` buffer in the balance cache on the action (``written``: a JSON
map ``"data path|index" → crc``). Kept in the action, the record is saved with the .blend and
undone and redone together with the keys. A curve is rewritten when its new keys' CRC differs
from the record, when it has no record (the keys of the run itself, before the first re-blend),
or when it is missing or has another number of keys. With ``force`` (the panel's buttons and
the Re-blend button) every curve is rewritten, so a hand edit of these rotation keys is
replaced; a slider move rewrites only the curves whose blended keys change.

Handles, later: ``FCurve.update()`` (sorting and recalculating every handle) costs about twice
the ``co`` write itself. The result's keys are LINEAR on every frame, so handles do not change
how the curves play; a slider move in the UI (``defer_handles``) writes the keys at once and
recalculates the handles of the curves it rewrote once the slider rests
(:data:`HANDLE_DELAY_S` after the last move, a ``bpy.app.timers`` timer) and before any save
(:func:`flush_handles` in ``save_pre``), so the Graph Editor and a saved file always show
handles that fit the keys. Without an event loop (``blender -b``, the bpy module) nothing is
deferred.
"""
from __future__ import annotations

import json
import zlib
from dataclasses import dataclass

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core import blend as blend_mod
from ..core import limb_basis
from ..core import quaternion as Q
from ..core import rig as rig_mod
from ..core.errors import R2ETError
from . import key_writer

CACHE_KEY = "r2et_balance_cache"
"""ID property of a result action holding the re-blend cache (:mod:`.balance`)."""
WRITTEN_KEY = "written"
"""Entry of the balance cache group: the CRC of the keys each rewrite left (JSON)."""


HANDLE_DELAY_S = 0.25
"""Seconds after the last slider move at which the rewritten curves' handles are recalculated."""
defer_without_event_loop = False
"""Tests and ``perf/reblend.py``: defer handles also without an event loop (where no timer
fires, so they call :func:`flush_handles` themselves)."""
_DEFERRED: dict[str, set[str]] = {}
"""Object name → the curves (``"data path|index"``) of its result action whose handles wait."""


def flush_handles(*_args) -> None:
    """Recalculate the handles of every curve a deferred write left (the timer, ``save_pre``,
    and anyone who reads handles); curves or objects gone since are skipped."""
    pending = dict(_DEFERRED)
    _DEFERRED.clear()
    for name, curves in pending.items():
        obj = bpy.data.objects.get(name)
        ad = getattr(obj, "animation_data", None)
        if ad is None or ad.action is None or ad.action_slot is None:
            continue
        channelbag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
        for fc in channelbag.fcurves if channelbag is not None else ():
            if f"{fc.data_path}|{fc.array_index}" in curves:
                fc.update()
    return None  # a timer that does not repeat


def _defer(obj, curves: set[str]) -> None:
    _DEFERRED.setdefault(obj.name, set()).update(curves)
    if bpy.app.timers.is_registered(flush_handles):
        bpy.app.timers.unregister(flush_handles)
    bpy.app.timers.register(flush_handles, first_interval=HANDLE_DELAY_S)


def pending_handles() -> dict[str, set[str]]:
    """A copy of what waits for :func:`flush_handles`."""
    return {k: set(v) for k, v in _DEFERRED.items()}


@dataclass
class Plan:
    channelbag: object
    writes: list
    """(F-curve or None, data path, index, bone, co (2T,) float32, crc)"""
    frames: int


_FACTORS: dict = {}
"""Memo of :func:`..core.limb_basis.limb_basis` per cache identity (a slider calls a re-blend
many times for the same cache)."""


def _factors(cache, identity):
    if identity is None:
        return limb_basis.limb_basis(cache.rig, cache.bones, cache.extra_rotations)
    if identity not in _FACTORS:
        _FACTORS.clear()  # one cache at a time: the one being balanced
        _FACTORS[identity] = limb_basis.limb_basis(cache.rig, cache.bones, cache.extra_rotations)
    return _FACTORS[identity]


_ROWS: dict = {}
"""Memo of the last keys computed per rewritten bone: {cache identity: {bone: (settings of its
joint, (name, path, co))}}. A slider move changes one joint's settings, so the other bones'
keys are taken from here instead of being blended and posed again."""


def cache_identity(action, cache) -> tuple:
    """What a cache's keys are computed from, cheaply: the action, its cache's description and
    sums of the cached intermediates (a cache is written once per run)."""
    return (action.session_uid, action[CACHE_KEY]["meta"], float(cache.q_sem.sum()), float(cache.q_shape.sum()),
            float(cache.w.sum()), tuple(float(e.sum()) for e in cache.extra_rotations.values()))


def _channels(cache, bones: list[int], basis: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """(bone name, data path, co (C, 2T) float32) of each of ``bones`` (indices into
    ``cache.bones``), from their basis rotations (len(bones), T, 4)."""
    t = cache.num_frames
    modes = [cache.rotation_modes[i] for i in bones]
    quats = [k for k, mode in enumerate(modes) if mode == "QUATERNION"]
    continuous = dict(zip(quats, Q.make_continuous(basis[quats], axis=1))) if quats else {}  # in one go
    out = []
    for k, (i, mode) in enumerate(zip(bones, modes)):
        name = cache.rig.bone_names[cache.bones[i]]
        if k in continuous:
            path, values = "rotation_quaternion", continuous[k]  # as key_writer._rotation_channels
        else:
            path, values = key_writer._rotation_channels(mode, basis[k])
        co = np.empty((values.shape[1], 2 * t), dtype=np.float32)
        co[:, 0::2] = cache.frames
        co[:, 1::2] = values.T
        out.append((name, f'pose.bones["{bpy.utils.escape_identifier(name)}"].{path}', co))
    return out


def _rows(cache, settings, identity) -> list[tuple[str, str, np.ndarray]]:
    """:func:`_channels` of every rewritten bone."""
    factors = _factors(cache, identity)
    everyone = list(range(len(cache.bones)))
    if factors is None:
        rotations = blend_mod.blend_numpy_per_frame(cache.q_sem, cache.q_shape, cache.w, settings.strength,
                                                    settings.weights, settings.fixed)
        basis = rig_mod.pose_from_result(cache.rig, rotations, cache.root_positions, cache.extra_rotations)[0]
        return _channels(cache, everyone, basis[:, cache.bones].transpose(1, 0, 2))
    # The usual limbs: each bone's keys follow its own joint (and that joint's settings) alone.
    strength = np.ascontiguousarray(settings.strength).tobytes()
    wanted = [(strength, np.ascontiguousarray(settings.weights[:, j]).tobytes(),
               np.ascontiguousarray(settings.fixed[:, j]).tobytes()) for j in factors.joints]
    if identity is None:
        memo = {}
    else:
        if identity not in _ROWS:
            _ROWS.clear()  # one cache at a time: the one being balanced
            _ROWS[identity] = {}
        memo = _ROWS[identity]
    missing = [i for i in everyone if i not in memo or memo[i][0] != wanted[i]]
    if missing:
        part = factors.subset(missing)
        rotations = blend_mod.blend_joints_per_frame(cache.q_sem, cache.q_shape, cache.w, settings.strength,
                                                     settings.weights, settings.fixed, part.joints)
        for i, row in zip(missing, _channels(cache, missing, part.basis(rotations))):
            memo[i] = (wanted[i], row)
    return [memo[i][1] for i in everyone]


def plan(obj, cache, channelbag, settings, identity=None) -> Plan:
    """Blend and pose everything a rewrite needs (no key changes yet). ``cache``: a
    :class:`.balance.Cache`; ``settings``: :class:`.balance.Settings`; ``identity``: the
    cache's :func:`cache_identity` (None: nothing is taken from or kept in the memo)."""
    for name in cache.rig.bone_names:
        if name not in obj.pose.bones:
            raise R2ETError(f"'{cache.action}' was made for another armature: '{obj.name}' has no bone '{name}'")
    writes = []
    for name, path, co in _rows(cache, settings, identity):
        for i in range(co.shape[0]):
            writes.append((channelbag.fcurves.find(path, index=i), path, i, name, co[i], zlib.crc32(co[i])))
    return Plan(channelbag=channelbag, writes=writes, frames=cache.num_frames)


def _record(group) -> dict:
    try:
        record = json.loads(group[WRITTEN_KEY])
    except (KeyError, TypeError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def write(obj, p: Plan, group, *, force: bool = False, defer_handles: bool = False) -> tuple[int, int]:
    """Rewrite the planned F-curves whose keys change (all with ``force``; existing keys in
    place, recreated when their count differs) and record what was written in ``group`` (the
    action's balance cache). ``defer_handles`` (a UI slider; ignored without an event loop):
    the handles of curves rewritten in place are recalculated later (module docstring).
    Returns (keys written, curves written)."""
    record = {} if force else _record(group)
    defer = defer_handles and (defer_without_event_loop or not bpy.app.background)
    deferred: set[str] = set()
    keys = curves = 0
    n = p.frames
    for fc, path, index, bone, co, crc in p.writes:
        name = f"{path}|{index}"
        if fc is not None and record.get(name) == crc and len(fc.keyframe_points) == n:
            continue
        if fc is None:
            fc = p.channelbag.fcurves.new(path, index=index, group_name=bone)
        points = fc.keyframe_points
        fresh = len(points) != n
        if fresh:
            points.clear()
            points.add(n)
            points.foreach_set("interpolation", np.full(n, key_writer._LINEAR, dtype=np.int32))
        points.foreach_set("co", co)
        if defer and not fresh:
            deferred.add(name)
        else:
            fc.update()
        record[name] = crc
        keys += n
        curves += 1
    if curves or WRITTEN_KEY not in group:
        group[WRITTEN_KEY] = json.dumps(record)
    if curves:
        obj.update_tag(refresh={"TIME"})
    if deferred:
        _defer(obj, deferred)
    return keys, curves
