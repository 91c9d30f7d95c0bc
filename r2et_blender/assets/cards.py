"""Character cards: the JSON files next to each bundled character in ``assets/characters/``.

A card is both the builder's input (what to build) and its record (what was built and measured).

Input fields (written by hand)::

    name          file stem of the character (NAME.json, NAME.glb), a Python identifier
    split         "train" or "val" (validation characters are never seen in training)
    rest          "T" (arms horizontal) or "A" (anny's native rest: arms about 45 degrees down)
    description   one line for people
    phenotype     the six anny phenotype knobs, each in [0, 1], passed to anny exactly as written:
                  gender (0 male .. 1 female), age (anny's scale: 0.415 ~ 11 y, 0.67 ~ 16 y,
                  0.77 ~ 18 y, 0.83 ~ 64 y, 1.0 ~ 110 y), muscle, weight, height, proportions
    local_changes anny local shape changes {label: value in [-1, 1]} ({} for none)

Fields the builder writes (the ``measured`` block and the provenance)::

    measured.height_m            standing height: vertical extent of the mesh in the canonical T-pose
    measured.torso_width_m       widest extent in X (left-right) of the torso vertices, canonical
                                 T-pose; torso vertices are those whose largest skin weight (merged
                                 onto the 22 canonical joints) is on Hips, Spine, Spine1 or Spine2
                                 and whose weight on LeftShoulder, LeftArm, RightShoulder and
                                 RightArm together is below 0.1 (this leaves out the armpit skin)
    measured.torso_width_ratio   torso_width_m / height_m
    measured.vertices, .faces    mesh size (faces are triangles)
    measured.bones               bones in the armature
    anny                         anny version, rig, topology and local-change set used
    licence                      licence of the built file

The measurements are taken on the character as the project reads it back from its .glb
(:func:`r2et_blender.blender.scene_reader.read_character`), so a test can recompute them exactly.
This module imports neither ``bpy`` nor ``anny``.
"""
from __future__ import annotations

import json
import keyword
from pathlib import Path
from typing import Iterable

import numpy as np

from ..core import skeleton
from ..paths import CHARACTERS_DIR

PHENOTYPE_KNOBS: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
SPLITS: tuple[str, ...] = ("train", "val")
RESTS: tuple[str, ...] = ("T", "A")
TORSO_JOINTS: tuple[int, ...] = skeleton.VERTEX_SETS["body"]
"""Hips, Spine, Spine1, Spine2: the joints whose dominant vertices make the torso."""
ARM_ROOT_JOINTS: tuple[int, ...] = tuple(skeleton.JOINT_INDEX[n] for n in (
    "LeftShoulder", "LeftArm", "RightShoulder", "RightArm"))
TORSO_MAX_ARM_WEIGHT = 0.1
"""Torso vertices carry less than this weight on the shoulders and upper arms: the armpit skin,
which the arms carry outwards in the T-pose, would measure the shoulders rather than the trunk."""

INPUT_FIELDS: tuple[str, ...] = ("name", "split", "rest", "description", "phenotype", "local_changes")
FIELD_ORDER: tuple[str, ...] = (*INPUT_FIELDS, "measured", "anny", "file", "licence")

LICENCE = (
    "CC0-1.0 body model data by NAVER Labs (anny {version}: MakeHuman/MPFB2 base mesh, blend "
    "shapes, Mixamo-named rig and skin weights, all CC0-1.0); posed, skinned and written to glTF "
    "by r2et-blender's character builder (r2et_blender/assets/build_characters.py)"
)


class CardError(ValueError):
    """A card is malformed (missing field, value out of range, unknown knob)."""


def validate_card(card: dict, *, source: str = "") -> dict:
    """Check a card's input fields; returns the card. Raises :class:`CardError`."""
    where = f"{source}: " if source else ""
    missing = [f for f in INPUT_FIELDS if f not in card]
    if missing:
        raise CardError(f"{where}missing field(s) {', '.join(missing)}")
    name = card["name"]
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise CardError(f"{where}name {name!r} is not an identifier")
    if card["split"] not in SPLITS:
        raise CardError(f"{where}split {card['split']!r} is not one of {SPLITS}")
    if card["rest"] not in RESTS:
        raise CardError(f"{where}rest {card['rest']!r} is not one of {RESTS}")
    phenotype = card["phenotype"]
    if not isinstance(phenotype, dict) or set(phenotype) != set(PHENOTYPE_KNOBS):
        raise CardError(f"{where}phenotype must give exactly the knobs {', '.join(PHENOTYPE_KNOBS)}")
    for knob, value in phenotype.items():
        if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
            raise CardError(f"{where}phenotype {knob}={value!r} is not a number in [0, 1]")
    changes = card["local_changes"]
    if not isinstance(changes, dict):
        raise CardError(f"{where}local_changes must be an object {{label: value}}")
    for label, value in changes.items():
        if not isinstance(value, (int, float)) or not -1.0 <= value <= 1.0:
            raise CardError(f"{where}local change {label}={value!r} is not a number in [-1, 1]")
    return card


def card_path(name: str, directory: Path | str = CHARACTERS_DIR) -> Path:
    return Path(directory) / f"{name}.json"


def load_card(path: Path | str) -> dict:
    path = Path(path)
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise CardError(f"{path.name}: cannot read the card ({exc})") from None
    validate_card(card, source=path.name)
    if card["name"] != path.stem:
        raise CardError(f"{path.name}: name {card['name']!r} does not match the file name")
    return card


def load_cards(directory: Path | str = CHARACTERS_DIR) -> list[dict]:
    """All cards of a folder, sorted by name."""
    return [load_card(p) for p in sorted(Path(directory).glob("*.json"))]


def card_text(card: dict) -> str:
    """The card as JSON text, fields in a fixed order (deterministic files)."""
    ordered = {k: card[k] for k in FIELD_ORDER if k in card}
    ordered.update({k: v for k, v in card.items() if k not in ordered})
    return json.dumps(ordered, indent=2, ensure_ascii=False) + "\n"


def body_measurements(vertices: np.ndarray, weights: np.ndarray) -> dict[str, float]:
    """Standing height and torso width of a body in the canonical frame (Y-up, left +X).

    ``vertices``: (V, 3) canonical T-pose vertices (metres); ``weights``: (V, 22) skin weights on
    the canonical joints (e.g. :class:`~r2et_blender.core.types.Character` arrays).
    """
    v = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights)
    height = float(np.ptp(v[:, 1]))
    torso = np.isin(np.argmax(w, axis=1), TORSO_JOINTS) & (w[:, ARM_ROOT_JOINTS].sum(axis=1) < TORSO_MAX_ARM_WEIGHT)
    if not torso.any():
        raise ValueError("no vertex is dominated by the torso joints")
    width = float(np.ptp(v[torso, 0]))
    return {
        "height_m": round(height, 4),
        "torso_width_m": round(width, 4),
        "torso_width_ratio": round(width / height, 4),
    }


_README_HEAD = """\
# Bundled characters

Skinned humanoids for training, validating and demonstrating the retargeter: each character is a
standard glTF binary (`NAME.glb`: one armature with Mixamo bone names, without prefix, and one
skinned mesh, at most 4 bone influences per vertex, metres, feet on the floor, facing Blender's
-Y, left side at +X) with a card (`NAME.json`: phenotype, rest pose, split, measurements).

**This file is generated** by the builder from the cards; edit the cards (or the text in
`r2et_blender/assets/cards.py`), then rebuild (`--readme-only` rewrites just this file).

## Origin and licence

- Bodies, rig and skin weights come from anny {version} (the `anny` package on PyPI), NAVER
  Labs' parametric body model built on the MakeHuman community's assets (adapted from MPFB2):
  the base mesh, blend shapes, the Mixamo-named rig (`rig.mixamo.json`) and its artist-made skin
  weights (`weights.mixamo.json`) are **CC0-1.0** (see `anny/data/mpfb2/LICENSE.md` in the
  installed package); anny's code is Apache-2.0 and is not part of these files.
- The characters (the `.glb` files and their cards) are released under CC0-1.0 as well. They
  were generated from the cards below by r2et-blender's builder; no scan, photograph or
  third-party character file is involved. The bone names follow the Mixamo naming convention
  (MPFB2's Mixamo-compatible rig); no Adobe Mixamo data is involved.
- anny's non-commercial extras (SMPL/SMPL-X topologies, downloaded on demand) are never used.

## How they are made

For each card the builder evaluates anny (`Anny(rig="{rig}", topology="{topology}",
local_changes="{local_changes}")`, float64, CPU) with the card's phenotype knobs and local changes,
takes its rest mesh and skeleton (anny's native rest is an A-pose: arms about 45 degrees down,
elbows slightly bent), and for `"rest": "T"` poses the arms straight and horizontal (palms down)
by linear blend skinning with anny's own weights. It keeps each vertex's 4 largest weights
(renormalised), puts the feet on the floor and the hips above the origin, builds the armature (bone
heads at anny's joints, tails towards the child joint, anny's bone rolls) and the mesh in an empty
Blender scene and exports them with Blender's glTF exporter. The mesh keeps anny's full
resolution (no decimation, no UVs, no materials). It then reads the file back through the
project's scene reader and records the measurements in the card.

Rebuild (needs the `assets` extras; nothing is downloaded at run time). anny's first model
build on a machine takes one to two minutes and about 2 GB of memory and caches about 1.1 GB
under `$ANNY_CACHE_DIR` or else `~/.cache/anny` (`--anny-cache DIR` overrides; anny does not
follow `XDG_CACHE_HOME`); with the cache, the whole cast builds in about 15 seconds:

```bash
pip install "torch==2.13.0" "numpy<2" -e ".[blender,assets]"
python -m r2et_blender.assets.build_characters                 # the whole cast, in place
python -m r2et_blender.assets.build_characters --only NAME     # one character
python -m r2et_blender.assets.build_characters --out /tmp/cast # elsewhere (cards are copied)
```

The output is deterministic for a given card, anny version and Blender version.

## Measurements

Taken on the character as read back by `read_character` (canonical T-pose, Y-up): **height** is
the vertical extent of the mesh; **torso width** is the widest left-right extent of the vertices
whose largest skin weight (merged onto the 22 canonical joints) is on Hips, Spine, Spine1 or
Spine2 and that have less than 0.1 of their weight on the shoulders and upper arms (LeftShoulder,
LeftArm, RightShoulder, RightArm: this leaves out the armpit skin, which the T-pose carries
outwards with the arms); the **ratio** is width / height.

## The cast
"""


def readme_text(cards: Iterable[dict]) -> str:
    """The README of the character folder, with a table of the cast from the cards."""
    cards = sorted(cards, key=lambda c: (SPLITS.index(c["split"]), c["name"]))
    built = next((c["anny"] for c in cards if "anny" in c), {})
    head = _README_HEAD.format(
        version=built.get("version", "?"), rig=built.get("rig", "mixamo"),
        topology=built.get("topology", "?"), local_changes=built.get("local_changes", "?"),
    )
    rows = ["| name | split | rest | height (m) | torso width / height | vertices | description |",
            "| --- | --- | --- | ---: | ---: | ---: | --- |"]
    for c in cards:
        m = c.get("measured", {})
        rows.append(
            f"| `{c['name']}` | {c['split']} | {c['rest']} | {m.get('height_m', float('nan')):.3f} "
            f"| {m.get('torso_width_ratio', float('nan')):.3f} | {m.get('vertices', 0)} | {c['description']} |"
        )
    lines = [head, *rows, ""]
    for split in SPLITS:
        ratios = [c["measured"]["torso_width_ratio"] for c in cards if c["split"] == split and "measured" in c]
        if ratios:
            lines.append(f"- {split}: {len(ratios)} characters, torso width / height "
                         f"{min(ratios):.3f} to {max(ratios):.3f}")
    return "\n".join(lines) + "\n"
