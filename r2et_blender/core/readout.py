"""The add-on's quality readout after a run: penetration % and hand contact distance of Copy vs
the result on the target's posed mesh (bpy-free).

The measures are the benchmark's (:mod:`.metrics`: :class:`~.metrics.BodyGeometry`,
:func:`~.metrics.pose_mesh`, :func:`~.metrics.mesh_measures`, :data:`~.metrics.CONTACT_CM`) with
the numpy-only inside test and distance of :mod:`.surface_queries` (``inside="ray"``: no libigl,
which Blender does not ship, and milliseconds per frame), on an even sub-sample of the clip's
frames: every ``frame_step``-th, at most :data:`READOUT_FRAMES` (16) of them. The source's frames
are only classified (its hands touching its body or not), which is all the contact definition
needs. The target's (and the source's) body geometry is kept between runs, keyed by the mesh's
content (:func:`body_geometry`).
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

from . import metrics
from .methods import Copy
from .types import Character, Motion, RetargetResult

SOURCE_CONTACT = "source_contact"
"""Contact = mean hand-to-body distance of the target over the frames where the source
performer's hand touches its own body (within CONTACT_CM; the benchmark's definition)."""
COPY_NEAR_BODY = "copy_near_body"
"""Without the performer's body: over the frames where Copy's hand is within CONTACT_CM of the
target's body."""
DEFINITIONS = {
    SOURCE_CONTACT: "frames where the source's hand touches its body",
    COPY_NEAR_BODY: f"frames where Copy's hand is within {metrics.CONTACT_CM:g} cm of the target's body",
}


READOUT_FRAMES = 16
"""Frames measured per clip at most (evenly spread)."""
_GEOMETRY_CACHE: "OrderedDict[str, metrics.BodyGeometry]" = OrderedDict()
_GEOMETRY_CACHE_SIZE = 8


def body_geometry(character: Character) -> metrics.BodyGeometry:
    """The readout's :class:`~.metrics.BodyGeometry` (``inside="ray"``) of ``character``, cached
    by the content of its mesh, weights and skeleton (a changed mesh is a new entry)."""
    h = hashlib.blake2b(digest_size=16)
    for a in (character.vertices, character.faces, character.weights, character.offsets):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    key = h.hexdigest()
    geo = _GEOMETRY_CACHE.get(key)
    if geo is None:
        geo = metrics.BodyGeometry.of(character.vertices, character.faces, character.weights,
                                      character.offsets, inside="ray")
        _GEOMETRY_CACHE[key] = geo
        while len(_GEOMETRY_CACHE) > _GEOMETRY_CACHE_SIZE:
            _GEOMETRY_CACHE.popitem(last=False)
    else:
        _GEOMETRY_CACHE.move_to_end(key)
    return geo


def sample_frames(num_frames: int, frame_step: int = 4, max_frames: int = READOUT_FRAMES) -> np.ndarray:
    """Every ``frame_step``-th frame, thinned evenly to at most ``max_frames``."""
    frames = np.arange(0, num_frames, max(int(frame_step), 1))
    if len(frames) > max_frames:
        frames = np.unique(np.linspace(0, num_frames - 1, max(int(max_frames), 1)).round().astype(int))
    return frames


def _measure(geo, rotations, root_positions, offsets, frames, hands_at=None) -> metrics.MeshMeasures:
    posed, _ = metrics.pose_mesh(geo, rotations[frames], root_positions[frames], offsets)
    return metrics.mesh_measures(geo, posed, hands_at=hands_at)


def source_touching(geo: metrics.BodyGeometry, rotations, root_positions, offsets, frames) -> dict[str, np.ndarray]:
    """Per hand, a bool per frame of ``frames``: the hand touches its own body (a hand vertex
    inside it, or within :data:`~.metrics.CONTACT_CM` of its surface) — what
    ``mesh_measures(...).hand_distance <= CONTACT_CM`` says, decided without the exact distance."""
    posed, _ = metrics.pose_mesh(geo, rotations[frames], root_positions[frames], offsets)
    out = {k: np.zeros(len(frames), dtype=bool) for k in geo.hands}
    limit = metrics.CONTACT_CM / 100.0
    names = [k for k, idx in geo.hands.items() if len(idx)]
    if not names:
        return out
    both = np.concatenate([geo.hands[k] for k in names])
    ends = np.cumsum([len(geo.hands[k]) for k in names])
    for i, v in enumerate(posed):
        surface = None
        inside = np.split(geo.inside_mask(v, v[both]), ends[:-1])
        for k, ins in zip(names, inside):
            idx = geo.hands[k]
            if ins.any():
                out[k][i] = True
                continue
            surface = surface if surface is not None else geo.triangle_groups(v)
            out[k][i] = 100.0 * geo.hand_distance(v, v[idx], k, surface, upto=limit) <= metrics.CONTACT_CM
    return out


def _penetration_pct(m: metrics.MeshMeasures) -> float:
    """Pooled over the limbs, seams excluded (as the benchmark pools a window)."""
    n = len(next(iter(m.inside.values())))
    total_in = sum(float(v.sum()) for v in m.inside.values())
    total_n = max(sum(m.counted[k] * n for k in m.inside), 1)
    return 100.0 * total_in / total_n


def _contact(m: metrics.MeshMeasures, touching: dict[str, np.ndarray]) -> tuple[float | None, int]:
    c = np.array([m.hand_distance[k][i] for k in touching for i in np.flatnonzero(touching[k])], np.float64)
    c = c[np.isfinite(c)]
    return (float(c.mean()) if len(c) else None), int(len(c))


def clip_readout(motion: Motion, character: Character, result: RetargetResult, frame_step: int = 4,
                 max_frames: int = READOUT_FRAMES, geo: metrics.BodyGeometry | None = None) -> dict | None:
    """Penetration % and contact (cm) of Copy and of ``result`` on ``character``'s mesh.

    Returns None when the character has no skinned mesh. ``contact_definition`` says which
    contact was measured (:data:`SOURCE_CONTACT` when ``motion.source`` has a mesh, else
    :data:`COPY_NEAR_BODY`); a contact is None when no frame qualifies.
    """
    if not character.has_mesh:
        return None
    t = min(motion.num_frames, result.num_frames)
    frames = sample_frames(t, frame_step, max_frames)
    if geo is None:
        geo = body_geometry(character)
    copy = Copy().retarget(motion, character)
    src = motion.source
    if src is not None and src.has_mesh:
        definition = SOURCE_CONTACT
        touching = source_touching(body_geometry(src), motion.rotations, motion.root_positions, src.offsets, frames)
        m_copy = _measure(geo, copy.rotations, copy.root_positions, character.offsets, frames, hands_at=touching)
    else:
        definition = COPY_NEAR_BODY
        m_copy = _measure(geo, copy.rotations, copy.root_positions, character.offsets, frames)
        touching = {k: v <= metrics.CONTACT_CM for k, v in m_copy.hand_distance.items()}
    same = (np.array_equal(result.rotations[:t], copy.rotations[:t])
            and np.array_equal(result.root_positions[:t], copy.root_positions[:t]))
    m_res = m_copy if same else _measure(geo, result.rotations, result.root_positions, character.offsets,
                                         frames, hands_at=touching)
    out = {"method": result.method, "frames": int(len(frames)), "clip_frames": int(t),
           "contact_definition": definition, "contact_definition_text": DEFINITIONS[definition],
           "contact_threshold_cm": metrics.CONTACT_CM}
    for name, m in (("copy", m_copy), ("result", m_res)):
        contact, samples = _contact(m, touching)
        out[name] = {"penetration_pct": _penetration_pct(m), "contact_cm": contact, "contact_samples": samples}
    return out


def format_readout(readout: dict | None) -> str:
    """One short line: ``penetration 3.1 % → 1.2 %, contact 4.0 → 2.1 cm`` (Copy → result)."""
    if readout is None:
        return "no readout (the target has no skinned mesh)"
    c, r = readout["copy"], readout["result"]
    line = f"penetration {c['penetration_pct']:.1f} % → {r['penetration_pct']:.1f} %"
    if c["contact_cm"] is None and r["contact_cm"] is None:
        return line + ", no hand contact"
    fmt = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    return line + f", contact {fmt(c['contact_cm'])} → {fmt(r['contact_cm'])} cm"
