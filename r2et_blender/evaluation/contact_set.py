"""A contact-rich validation set authored by code (issue #15; no captured data): on a performer
character, one clip per self-contact, each held for about a second and approached from (and
left back to) a neutral pose.

Clips (:data:`CLIPS`): a clap in front of the chest, a hand on the belly, a hand on the heart,
both hands on the hips, a hand on the side of the head, a hand on the lower back and folded arms
(the forearms across the belly). Each contact pose is solved on the performer's own body: the
arm's wrist is put (closed-form two-bone IK, :func:`.contact_transfer.two_bone_ik`, from the
neutral pose) at a point of the body part's hull (:func:`.self_contacts.surface_point`), moved
out along the surface normal by the smallest step (of :data:`STEP_M`) that leaves the hand (or
forearm) outside the hull; the clap's hands are brought together in front of the chest the same
way. Timing at 30 fps: 10 frames neutral, 15 approaching (smoothstep), 30 held, 15 leaving, 10
neutral.

The clips depend on the performer's body, so they are cached per performer (``.npz`` under the
cache folder's ``contact_set/``, named by a digest of its offsets, mesh and :data:`VERSION`).

Frames and units: the canonical frame (Y-up, front +Z, left +X), metres, local rotations
(w, x, y, z) of the 22-joint skeleton. numpy only.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..core import contact_features as CF
from ..core import contact_transfer as CT
from ..core import kinematics
from ..core import quaternion as Q
from ..core import self_contacts as SC
from ..core import skeleton
from ..core.demo_motion import _ARM_POSES, pose_from_directions
from ..core.types import Character, Motion

__all__ = ["VERSION", "FPS", "CLIPS", "STEP_M", "neutral_pose", "contact_pose", "clip", "contact_clips"]

VERSION = 1
FPS = 30.0
STEP_M = 0.005
J = skeleton.JOINT_INDEX
_NEUTRAL, _APPROACH, _HOLD = 10, 15, 30

CLIPS: dict[str, tuple[tuple[int, str, float, float, int], ...]] = {
    # name: ((arm, part, height, angle, region), ...); region 0/1 hand, 2/3 forearm of :data:`.contact_features.REGIONS`
    "belly": ((1, "Spine", 0.5, -0.35, 1),),
    "heart": ((0, "Spine2", 0.5, 0.45, 0),),
    "hips": ((0, "Hips", 0.6, np.pi / 2, 0), (1, "Hips", 0.6, -np.pi / 2, 1)),
    "head": ((1, "Head", 0.5, -np.pi / 2, 1),),
    "back": ((0, "Spine", 0.3, 2.6, 0),),
    "folded": ((0, "Spine1", 0.55, -0.25, 2), (1, "Spine1", 0.35, 0.25, 3)),
    "clap": (),
}


def neutral_pose() -> np.ndarray:
    """(22, 4) standing, arms hanging a little away from the body (the demo motion's neutral)."""
    left = _ARM_POSES["neutral"]
    both = dict(left)
    both.update({k.replace("Left", "Right"): (-v[0], v[1], v[2]) for k, v in left.items()})
    return pose_from_directions(both)


def _first_clear(geo, candidates: np.ndarray, regions) -> np.ndarray:
    """The first of ``candidates`` (N, 22, 4) whose ``regions`` are all at least 2 mm outside."""
    d = CF.region_distances(geo, candidates)[0][:, list(regions)].min(axis=-1)
    ok = np.flatnonzero(d >= 0.002)
    return candidates[ok[0] if len(ok) else -1]


def contact_pose(geo: CF.ContactGeometry, name: str) -> np.ndarray:
    """(22, 4) the contact pose of clip ``name`` on the performer's contact geometry ``geo``."""
    q = neutral_pose()
    root = geo.offsets[0]
    steps = np.arange(0.0, 0.25, STEP_M)
    if name == "clap":
        chest = kinematics.rest_positions(geo.offsets)[J["Spine2"]] - root
        front = SC.surface_point(geo, J["Spine2"], 0.5, 0.0)[0][2] - root[2]
        z = max(front, 0.0) + 0.15
        cands = np.tile(q, (len(steps), 1, 1))
        for arm, sign in ((0, 1.0), (1, -1.0)):
            goal = chest + np.stack([sign * steps, np.zeros_like(steps), np.full_like(steps, z)], axis=-1)
            cands = CT.two_bone_ik(cands, geo.offsets, arm, goal)
        gap = SC.hand_gap(SC.posed_points(geo, cands)[0])
        ok = np.flatnonzero(gap >= 0.005)
        return cands[ok[0] if len(ok) else -1]
    for arm, part, height, angle, region in CLIPS[name]:
        point, normal = SC.surface_point(geo, J[part], height, angle)
        point = point - root
        cands = np.tile(q, (len(steps), 1, 1))
        if region >= 2:   # a forearm: the wrist across the body, the forearm's middle at the point
            across = np.array([-1.0 if arm == 0 else 1.0, 0.0, 0.0]) * 0.12
            goal = point + across + normal * steps[:, None]
        else:             # a hand: the wrist above the point by the hand's half length, hanging
            goal = point + normal * steps[:, None] + np.array([0.0, 0.06, 0.0])
        cands = CT.two_bone_ik(cands, geo.offsets, arm, goal)
        q = _first_clear(geo, cands, (region,))
    return q


def _smoothstep(t):
    return t * t * (3.0 - 2.0 * t)


def clip(geo: CF.ContactGeometry, name: str) -> np.ndarray:
    """(T, 22, 4) clip ``name``: neutral, approach, hold, leave, neutral (module docstring)."""
    a, b = neutral_pose(), contact_pose(geo, name)
    ramp = _smoothstep(np.linspace(0.0, 1.0, _APPROACH))
    weights = np.concatenate([np.zeros(_NEUTRAL), ramp, np.ones(_HOLD), ramp[::-1], np.zeros(_NEUTRAL)])
    return Q.nlerp(np.broadcast_to(a, (len(weights),) + a.shape), np.broadcast_to(b, (len(weights),) + b.shape),
                   weights[:, None, None])


def _digest(character: Character) -> str:
    h = hashlib.sha1(f"contact_set v{VERSION}".encode())
    for a in (character.offsets, character.vertices, character.weights):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def contact_clips(character: Character, cache: Path | None = None) -> list[Motion]:
    """The clips of :data:`CLIPS` performed by ``character`` (it is each motion's ``source``),
    read from or written to ``cache``/contact_set when given."""
    path = None if cache is None else Path(cache) / "contact_set" / f"{character.name}.{_digest(character)}.npz"
    if path is not None and path.is_file():
        with np.load(path) as data:
            rotations = {k: data[k] for k in data.files}
    else:
        geo = CF.geometry(character.offsets, character.vertices, character.weights)
        rotations = {name: clip(geo, name) for name in CLIPS}
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(path, **rotations)
    out = []
    for name, q in rotations.items():
        root = np.tile(character.offsets[0], (len(q), 1))
        out.append(Motion(name=f"contact_{name}", rotations=q, root_positions=root, fps=FPS,
                          offsets=character.offsets, source=character))
    return out
