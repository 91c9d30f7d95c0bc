"""Per-character tensors for training and the benchmark, read through the scene reader.

For each character file: the canonical T-pose offsets γ, which joints exist, the shape
descriptor φ, the T-pose mesh (vertices, faces), skin weights on the 22 joints, the vertex sets
and the body distance fields (reference §4), cached under ``CACHE/dataset/characters/`` keyed by
the file's bytes and the builder version. Canonical frame, metres.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import body, kinematics
from ..core.types import Character

VERSION = "1"
FIELD_RESOLUTION = 32
FIELD_TRUNCATION = 0.20


@dataclass
class CharacterTensors:
    name: str
    split: str
    offsets: np.ndarray          # (22, 3)
    present: np.ndarray          # (22,) bool
    phi: np.ndarray              # (22, 3)
    vertices: np.ndarray         # (V, 3) T-pose
    faces: np.ndarray            # (F, 3)
    weights: np.ndarray          # (V, 22)
    vertex_sets: dict[str, np.ndarray]
    fields: "body.BodyFields"
    card: dict = field(default_factory=dict)

    @property
    def tpose_positions(self) -> np.ndarray:
        return kinematics.rest_positions(self.offsets)

    @property
    def height(self) -> float:
        from ..core import skeleton

        return float(skeleton.height(self.offsets))

    def character(self) -> Character:
        """As a pure-data :class:`Character` (no rig: for methods and metrics, not for writing)."""
        return Character(name=self.name, offsets=self.offsets, present=self.present,
                         vertices=self.vertices, faces=self.faces, weights=self.weights)


def tensors_from_character(ch: Character, split: str = "", card: dict | None = None) -> CharacterTensors:
    if not ch.has_mesh:
        raise ValueError(f"character '{ch.name}' has no skinned mesh")
    tpose = kinematics.rest_positions(ch.offsets)
    fields = body.build_body_fields(ch.vertices, ch.faces, ch.weights, tpose,
                                    resolution=FIELD_RESOLUTION, truncation=FIELD_TRUNCATION)
    return CharacterTensors(
        name=ch.name, split=split, offsets=np.asarray(ch.offsets, np.float64), present=np.asarray(ch.present, bool),
        phi=body.shape_descriptor(ch.vertices, ch.weights), vertices=np.asarray(ch.vertices, np.float32),
        faces=np.asarray(ch.faces, np.int32), weights=np.asarray(ch.weights, np.float32),
        vertex_sets=body.vertex_sets(ch.weights), fields=fields, card=dict(card or {}),
    )


def save(t: CharacterTensors, path: Path) -> None:
    arrays = {"offsets": t.offsets, "present": t.present, "phi": t.phi, "vertices": t.vertices,
              "faces": t.faces, "weights": t.weights}
    arrays.update({f"set_{k}": v for k, v in t.vertex_sets.items()})
    arrays.update({f"field_{k}": v for k, v in t.fields.save().items()})
    arrays["meta"] = np.array(json.dumps({"name": t.name, "split": t.split, "card": t.card}))
    tmp = Path(path).with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def load(path: Path) -> CharacterTensors:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        sets = {k[4:]: z[k] for k in z.files if k.startswith("set_")}
        fields = body.BodyFields.load({k[6:]: z[k] for k in z.files if k.startswith("field_")})
        return CharacterTensors(meta["name"], meta["split"], z["offsets"], z["present"], z["phi"], z["vertices"],
                                z["faces"], z["weights"], sets, fields, meta["card"])


def read_character_file(path: Path) -> Character:
    """Import a character file into an empty scene and read it (the scene-reader path)."""
    import bpy

    from ..blender import file_io, scene_reader

    bpy.ops.wm.read_homefile(use_empty=True)
    arm = file_io.pick_armature(file_io.import_file(path), role="target", path=path)
    return scene_reader.read_character(arm, require_mesh=True)


def build_characters(files: list[Path], cache: Path, progress: bool = True) -> list[CharacterTensors]:
    """Tensors of every character file (card JSON next to a .glb gives its name and split)."""
    from tqdm import tqdm

    out_dir = Path(cache) / "dataset" / "characters"
    out_dir.mkdir(parents=True, exist_ok=True)
    result = []
    for path in tqdm(files, desc="characters", unit="character", disable=not progress):
        card_path = Path(path).with_suffix(".json")
        card = json.loads(card_path.read_text()) if card_path.is_file() else {}
        key = hashlib.sha1(Path(path).read_bytes() + VERSION.encode() + json.dumps(card, sort_keys=True).encode()).hexdigest()[:16]
        target = out_dir / f"{Path(path).stem}.{key}.npz"
        if not target.exists():
            ch = read_character_file(Path(path))
            ch.name = card.get("name", Path(path).stem)
            save(tensors_from_character(ch, card.get("split", ""), card), target)
        result.append(load(target))
    return result
