"""The body-normalised form in which R²ET sees a character: where it stands and how big its
units are cannot change the pose it gets.

Why: the networks were trained on characters standing at the origin in metres, 1.5–1.9 m tall.
A rig 5 m from the origin, in centimetres, or scaled ×1000 as an object feeds them offsets far
outside anything they saw (the reference position of the hips is one of the skeleton tokens), and
the contact thresholds are lengths. Normalising every input here makes the retarget invariant
by construction instead of by training:

- **scale**: every length is multiplied by ``REFERENCE_HEIGHT_M / h``, h the character's own
  reference height (:func:`.skeleton.height`), so every character is seen at one height;
- **place**: the hips' reference position (``offsets[0]``) becomes (0, y, 0), y the hips'
  height above the skeleton's lowest T-pose joint (after scaling) plus
  :data:`LOWEST_JOINT_HEIGHT_M`, the height at which the training cast's lowest joint (a toe)
  stands above its floor; the mesh moves with it;
- **facing**: the root's facing yaw is removed from the motion by
  :func:`.root_motion.facing_relative` before the networks run (not here).

Rotations are unchanged by all three, so the result's rotations apply to the original
character as they are; its root trajectory is computed from the original motion and character.

Frames and units: the canonical frame (Y-up, front +Z, left +X); input lengths in any unit,
output lengths in "reference metres" (a character of reference height). numpy only.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import kinematics, skeleton
from .errors import R2ETError
from .types import Character, Motion

__all__ = ["REFERENCE_HEIGHT_M", "LOWEST_JOINT_HEIGHT_M", "scale_to_reference", "offsets", "points",
           "character", "motion"]

REFERENCE_HEIGHT_M = 1.5
"""The reference height (:func:`.skeleton.height`, metres) every character is seen at: about
the training cast's mean (the bone-length sum is shorter than the standing height)."""
LOWEST_JOINT_HEIGHT_M = 0.03
"""Height of the lowest T-pose joint above the floor in the normalised form (metres), about the
toe joints' height in the training cast."""


def scale_to_reference(offsets_: np.ndarray) -> float:
    """The factor that brings a skeleton of ``offsets_`` (22, 3) to :data:`REFERENCE_HEIGHT_M`;
    an error for a skeleton of no (or no finite) height."""
    h = float(skeleton.height(np.asarray(offsets_, dtype=np.float64)))
    if not np.isfinite(h) or h <= 1e-9:
        raise R2ETError(f"the skeleton has no height (reference height {h!r}): cannot normalise it")
    return REFERENCE_HEIGHT_M / h


def _hips_reference(off: np.ndarray) -> np.ndarray:
    """The normalised hips reference position of already scaled offsets: (0, y, 0)."""
    rest = kinematics.rest_positions(off)
    return np.array([0.0, off[0, 1] - rest[:, 1].min() + LOWEST_JOINT_HEIGHT_M, 0.0])


def offsets(offsets_: np.ndarray) -> np.ndarray:
    """(22, 3) the normalised T-pose offsets of a skeleton (module docstring)."""
    off = np.asarray(offsets_, dtype=np.float64) * scale_to_reference(offsets_)
    out = off.copy()
    out[0] = _hips_reference(off)
    return out


def points(offsets_: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points ``p`` (..., 3) of a character with T-pose ``offsets_`` (its mesh, its root
    trajectory) in the normalised form: s · (p − o₀) + o₀', o₀ and o₀' the hips' reference
    position before and after."""
    s = scale_to_reference(offsets_)
    o0 = np.asarray(offsets_, dtype=np.float64)[0]
    o0_new = offsets(offsets_)[0]
    return s * (np.asarray(p, dtype=np.float64) - o0) + o0_new


_CACHE: dict[tuple[int, ...], tuple[Character, tuple]] = {}


def character(ch: Character) -> Character:
    """The normalised copy of a :class:`Character` (offsets, mesh; same joints, weights, faces;
    no rig: it is only looked at, never written). Cached for the last few characters, keyed by
    the identity of their arrays (the cache holds them, so an identity is not reused while its
    entry lives): the contact geometry cache downstream is keyed by the copy's arrays."""
    arrays = (ch.offsets, ch.vertices, ch.weights, ch.faces)
    key = tuple(id(a) for a in arrays)
    hit = _CACHE.get(key)
    if hit is None:
        verts = None if ch.vertices is None else points(ch.offsets, ch.vertices).astype(np.float32)
        norm = Character(name=ch.name, offsets=offsets(ch.offsets), present=ch.present, vertices=verts,
                         faces=ch.faces, weights=ch.weights, rig=None)
        if len(_CACHE) >= 8:
            _CACHE.pop(next(iter(_CACHE)))
        hit = _CACHE[key] = (norm, arrays)
    return hit[0]


def motion(m: Motion) -> Motion:
    """The normalised copy of a :class:`Motion`: the performer's offsets and root trajectory
    (and its body, when known) in the normalised form; rotations shared, not copied."""
    source = None if m.source is None else character(m.source)
    return replace(m, offsets=offsets(m.offsets), root_positions=points(m.offsets, m.root_positions),
                   source=source)
