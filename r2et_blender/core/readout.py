"""The add-on's quality readout after a run: penetration % and hand contact distance of Copy vs
the result on the target's posed mesh (bpy-free).

The measures are the benchmark's own (:mod:`.metrics`: :class:`~.metrics.BodyGeometry`,
:func:`~.metrics.pose_mesh`, :func:`~.metrics.mesh_measures`, :data:`~.metrics.CONTACT_CM`), on
an even sub-sample of the clip's frames so that a long clip reads out in about a second.
"""
from __future__ import annotations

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


def sample_frames(num_frames: int, frame_step: int = 4, max_frames: int = 60) -> np.ndarray:
    """Every ``frame_step``-th frame, thinned evenly to at most ``max_frames``."""
    frames = np.arange(0, num_frames, max(int(frame_step), 1))
    if len(frames) > max_frames:
        frames = np.unique(np.linspace(0, num_frames - 1, max(int(max_frames), 1)).round().astype(int))
    return frames


def _measure(geo, rotations, root_positions, offsets, frames, hands_at=None) -> metrics.MeshMeasures:
    posed, _ = metrics.pose_mesh(geo, rotations[frames], root_positions[frames], offsets)
    return metrics.mesh_measures(geo, posed, hands_at=hands_at)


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
                 max_frames: int = 60, geo: metrics.BodyGeometry | None = None) -> dict | None:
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
        geo = metrics.BodyGeometry.of(character.vertices, character.faces, character.weights, character.offsets)
    copy = Copy().retarget(motion, character)
    src = motion.source
    if src is not None and src.has_mesh:
        definition = SOURCE_CONTACT
        src_geo = metrics.BodyGeometry.of(src.vertices, src.faces, src.weights, src.offsets)
        m_src = _measure(src_geo, motion.rotations, motion.root_positions, src.offsets, frames)
        touching = {k: v <= metrics.CONTACT_CM for k, v in m_src.hand_distance.items()}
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
