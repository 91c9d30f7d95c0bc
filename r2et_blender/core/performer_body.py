"""A performer body for a motion without one: a template body fitted to the performer's skeleton.

Why: the performer's self-contacts (a hand on the belly, a clap, folded arms) are found on its
body, and most motion capture (a BVH file, an armature without a mesh) brings only a skeleton.
Without a body the contact step, the contact features and the contact transfer have nothing to
read, and a touching hand is carried like any other. A body of average build fitted to the
skeleton's bone lengths is a good guess of where the performer's surface was: the contacts
found on it are what the run uses, and the run report says that the body was fitted.

How (:func:`fit`): the template is a skinned T-pose body with the canonical 22 joints (shipped in
``models/``, made by :mod:`r2et_blender.assets.performer_templates` from the bundled cast's
average man and average woman, CC0). Each joint j gets the affine map

    x ↦ P[j] + A_j (x − P_t[j]),

P_t and P the template's and the performer's T-pose joint positions, A_j the 3 × 3 matrix that
takes j's bones to the performer's (the vectors to its children, least squares) and scales every
other direction by b = h / h_t, the ratio of the two skeletons' heights (a bone's length is
known, its girth is not: it grows with the whole body). Regularised towards b · I:

    A_j = (D D_tᵀ + μ b I)(D_t D_tᵀ + μ I)⁻¹,   μ = (:data:`REGULARISER` · h_t)²,

D_t, D (3, children) the bone vectors; a leaf joint gets b · I. Each vertex moves by the blend of
its joints' maps with its skin weights (linear blend skinning of the rest pose), so the body
follows the bones without tearing at the joints. Of the templates, :func:`choose` takes the one
whose proportions (joint positions over height, root-relative) are nearest the performer's.

Everything is in the canonical frame (Y up, front +Z, left +X), lengths in the skeleton's own
unit: the fitted body is in the performer's frame and unit whatever they are (the map takes the
template there). numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import kinematics, skeleton
from .errors import R2ETError
from .types import Character

__all__ = ["BodyTemplate", "REGULARISER", "INFLUENCES", "joint_maps", "fit", "choose", "fitted_performer",
           "summary", "save_templates", "load_templates"]

REGULARISER = 0.01
"""μ's length as a share of the template's height: bones much longer than it are matched
exactly, directions off the bones get the height ratio."""
INFLUENCES = 4
"""Skin weights kept per vertex in the shipped file (glTF's four)."""


@dataclass(frozen=True)
class BodyTemplate:
    """A skinned T-pose body on the canonical skeleton: ``offsets`` (22, 3), ``vertices``
    (V, 3) and ``weights`` (V, 22) (rows sum to 1), canonical frame, metres."""

    name: str
    offsets: np.ndarray
    vertices: np.ndarray
    weights: np.ndarray

    @property
    def height(self) -> float:
        return float(skeleton.height(self.offsets))


def joint_maps(template_offsets, offsets) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A (22, 3, 3), P_t (22, 3), P (22, 3)): each joint's linear map from the template's
    T-pose skeleton ``template_offsets`` to the performer's ``offsets`` and the two skeletons'
    T-pose joint positions (module docstring)."""
    p_t = kinematics.rest_positions(np.asarray(template_offsets, dtype=np.float64))
    p = kinematics.rest_positions(np.asarray(offsets, dtype=np.float64))
    h_t, h = float(skeleton.height(template_offsets)), float(skeleton.height(offsets))
    if not (np.isfinite(h) and np.isfinite(h_t) and h > 0 and h_t > 0):
        raise R2ETError("cannot fit a performer body: a skeleton has no height")
    b, mu = h / h_t, (REGULARISER * h_t) ** 2
    eye = np.eye(3)
    maps = np.empty((skeleton.NUM_JOINTS, 3, 3))
    for j in range(skeleton.NUM_JOINTS):
        kids = list(skeleton.children(j))
        if not kids:
            maps[j] = b * eye
            continue
        d_t = (p_t[kids] - p_t[j]).T   # (3, n)
        d = (p[kids] - p[j]).T
        maps[j] = (d @ d_t.T + mu * b * eye) @ np.linalg.inv(d_t @ d_t.T + mu * eye)
    return maps, p_t, p


def fit(template: BodyTemplate, offsets) -> np.ndarray:
    """(V, 3) the template's vertices fitted to the skeleton ``offsets`` (22, 3): every vertex
    moved by its skin weights' blend of the joints' maps (module docstring)."""
    maps, p_t, p = joint_maps(template.offsets, offsets)
    v = np.asarray(template.vertices, dtype=np.float64)
    w = np.asarray(template.weights, dtype=np.float64)
    local = v[:, None, :] - p_t[None]                          # (V, 22, 3)
    moved = np.einsum("jab,vjb->vja", maps, local) + p[None]   # (V, 22, 3)
    return np.einsum("vj,vja->va", w, moved)


def _proportions(offsets) -> np.ndarray:
    p = kinematics.rest_positions(np.asarray(offsets, dtype=np.float64))
    return (p - p[0]) / float(skeleton.height(offsets))


def choose(templates: list[BodyTemplate], offsets) -> BodyTemplate:
    """The template whose proportions (T-pose joints relative to the hips, over the height) are
    nearest those of ``offsets`` (least squares over the joints)."""
    if not templates:
        raise R2ETError("no performer body templates to fit")
    target = _proportions(offsets)
    return min(templates, key=lambda t: float(np.sum((_proportions(t.offsets) - target) ** 2)))


def fitted_performer(templates: list[BodyTemplate], offsets, present=None) -> tuple[Character, str]:
    """(the fitted :class:`Character`, the template's name): the nearest template
    (:func:`choose`) fitted to ``offsets``. The character has the template's skin weights and no
    faces (an empty (0, 3) array): it is only for finding the performer's contacts, which need
    points and weights, never for drawing or inside tests."""
    template = choose(templates, offsets)
    offsets = np.asarray(offsets, dtype=np.float64)
    present = np.ones(skeleton.NUM_JOINTS, bool) if present is None else np.asarray(present, bool)
    ch = Character(name=f"fitted {template.name}", offsets=offsets, present=present,
                   vertices=fit(template, offsets).astype(np.float32), faces=np.zeros((0, 3), np.int32),
                   weights=np.asarray(template.weights, dtype=np.float32))
    return ch, template.name


def summary(kind: str | None) -> str:
    """The run report's line for where the performer's body came from (``info["performer_body"]``
    of an R²ET result): said only when it was fitted."""
    if not kind or not kind.startswith("fitted "):
        return ""
    return f"performer body fitted to the skeleton ({kind[len('fitted '):].replace('_', ' ')} template)"


def save_templates(templates: list[BodyTemplate], path) -> Path:
    """Write ``templates`` to one ``.npz``: offsets and vertices float32, each vertex's
    :data:`INFLUENCES` largest weights (joint index uint8, weight float16, renormalised on load)."""
    arrays = {"names": np.array([t.name for t in templates])}
    for i, t in enumerate(templates):
        w = np.asarray(t.weights, dtype=np.float64)
        idx = np.argsort(-w, axis=1)[:, :INFLUENCES]
        arrays[f"{i}_offsets"] = np.asarray(t.offsets, np.float32)
        arrays[f"{i}_vertices"] = np.asarray(t.vertices, np.float32)
        arrays[f"{i}_joints"] = idx.astype(np.uint8)
        arrays[f"{i}_weights"] = np.take_along_axis(w, idx, axis=1).astype(np.float16)
    path = Path(path)
    np.savez_compressed(path, **arrays)
    return path


def load_templates(path) -> list[BodyTemplate]:
    """The templates of a file written by :func:`save_templates`; an :class:`R2ETError` for a
    file that is not one."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            out = []
            for i, name in enumerate(z["names"].tolist()):
                idx, wk = z[f"{i}_joints"].astype(np.int64), z[f"{i}_weights"].astype(np.float64)
                w = np.zeros((len(idx), skeleton.NUM_JOINTS))
                np.put_along_axis(w, idx, wk, axis=1)
                w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
                out.append(BodyTemplate(str(name), z[f"{i}_offsets"].astype(np.float64),
                                        z[f"{i}_vertices"].astype(np.float64), w))
    except (OSError, KeyError, ValueError) as exc:
        raise R2ETError(f"'{Path(path).name}' is no performer body file ({exc})") from exc
    if not out:
        raise R2ETError(f"'{Path(path).name}' holds no performer body")
    return out
