"""Self-contact measures of the benchmark (issue #15): does the target keep the performer's
self-contacts, and where on its body do they land?

Per contact type of :data:`.self_contacts.TYPES`, over the performer's contact frames (found by
:func:`.self_contacts.find` on the performer's body, per arm):

- ``hand_hand``: *kept* = share of the performer's hand-touching frames where the target's hands'
  sample points come within 3 cm (:data:`.self_contacts.HAND_HAND_TOUCH_M`);
- ``hand_torso``, ``hand_head``, ``forearm_torso``: *kept* = share of the performer's contact
  frames (per arm) where the target's hand (forearm) comes within 2 cm
  (:data:`.self_contacts.BODY_TOUCH_M`) of its body; *location error* = distance (cm) on the
  target between the corresponding point of the performer's contact (its part-normalised
  location carried to the target's part, :func:`.contact_transfer.landing_points`) and the
  target's hand (forearm) sample point nearest to it.

Distances are to the coarse convex part hulls of :mod:`.contact_features` (the surface the
contact steps work on), not the posed mesh; root at the origin (only the pose relative to the
root matters). numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import contact_features as CF
from ..core import contact_transfer as CT
from ..core import self_contacts as SC

__all__ = ["ContactAcc", "measure"]

_REGION = {"hand_torso": 0, "hand_head": 0, "forearm_torso": 2}


def measure(source_geo: CF.ContactGeometry, q_source, target_geo: CF.ContactGeometry, q_target,
            contacts: SC.SelfContacts | None = None) -> dict[str, dict[str, list]]:
    """Per contact type: ``kept`` (list of bools, one per performer contact frame and arm) and
    ``error_cm`` (list of floats; body contacts only) of target rotations ``q_target`` (T, 22, 4)
    against the performer's ``q_source`` (T, 22, 4); ``contacts``: the performer's, when already
    found."""
    out = {t: {"kept": [], "error_cm": []} for t in SC.TYPES}
    found = contacts if contacts is not None else SC.find(source_geo, q_source)
    if found is None:
        return out
    x, world, pos = SC.posed_points(target_geo, np.asarray(q_target, dtype=np.float64))
    clap = found.frames("hand_hand").all(axis=-1)
    if clap.any():
        out["hand_hand"]["kept"] = (SC.hand_gap(x[clap]) < SC.HAND_HAND_TOUCH_M).tolist()
    for kind, region0 in _REGION.items():
        loc = found.forearm if kind == "forearm_torso" else found.hand
        for arm in range(2):
            rows = np.flatnonzero(found.frames(kind)[:, arm])
            if not len(rows):
                continue
            region = region0 + arm
            pts = x[rows, region][:, target_geo.point_valid[region]]
            d = SC.part_distances(target_geo, pts, world[rows], pos[rows]).min(axis=-1).min(axis=-1)
            out[kind]["kept"].extend((d < SC.BODY_TOUCH_M).tolist())
            sub = SC.Location(*(getattr(loc, f)[rows] for f in SC.Location.__dataclass_fields__))
            land, _n = CT.landing_points(target_geo, sub, arm, world[rows], pos[rows])
            err = np.linalg.norm(pts - land[:, None], axis=-1).min(axis=-1) * 100.0
            out[kind]["error_cm"].extend(err[np.isfinite(err)].tolist())
    return out


@dataclass
class ContactAcc:
    """Pooled :func:`measure` results of one method on one group."""

    kept: dict = field(default_factory=lambda: {t: [] for t in SC.TYPES})
    error_cm: dict = field(default_factory=lambda: {t: [] for t in SC.TYPES})

    def add(self, measured: dict[str, dict[str, list]]) -> None:
        for t, m in measured.items():
            self.kept[t].extend(m["kept"])
            self.error_cm[t].extend(m["error_cm"])

    def summary(self) -> dict:
        """Per type: kept (%), median and mean location error (cm), frames counted."""
        out = {}
        for t in SC.TYPES:
            k = np.asarray(self.kept[t], dtype=bool)
            e = np.asarray(self.error_cm[t], dtype=np.float64)
            out[t] = {"kept_pct": float(100.0 * k.mean()) if len(k) else None,
                      "location_error_median_cm": float(np.median(e)) if len(e) else None,
                      "location_error_mean_cm": float(e.mean()) if len(e) else None,
                      "frames": int(len(k))}
        body = [t for t in SC.TYPES if t != "hand_hand"]
        k = np.asarray([v for t in body for v in self.kept[t]], dtype=bool)
        e = np.asarray([v for t in body for v in self.error_cm[t]], dtype=np.float64)
        out["hand_body"] = {"kept_pct": float(100.0 * k.mean()) if len(k) else None,
                            "location_error_median_cm": float(np.median(e)) if len(e) else None,
                            "location_error_mean_cm": float(e.mean()) if len(e) else None,
                            "frames": int(len(k))}
        return out
