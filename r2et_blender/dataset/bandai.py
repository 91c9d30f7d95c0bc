"""The Bandai Namco Research Motion Dataset in ../shared: archives, unpacking, splits.

The clips are CC BY-NC 4.0 (© 2022 Bandai Namco Research Inc.). They are unpacked into an
ignored cache folder, never into the repository.
"""
from __future__ import annotations

import json
import os
import tarfile
from dataclasses import dataclass
from pathlib import Path

from ..paths import REPO_ROOT

ARCHIVES = {
    "train": "dataset-2.tar.xz",        # unseen-motion validation uses the other archive
    "val": "dataset-1-subset.tar.xz",
}
"""Motion split → archive (train: dataset-2; validation of unseen motions: dataset-1-subset)."""

TEMPLATE_CLIP = "dataset-2_walk_normal_001.bvh"
"""Clip whose standing frame defines the T-pose of the (shared) Bandai skeleton for the whole
dataset, so every clip is expressed in the same canonical frames."""


def default_shared() -> Path:
    env = os.environ.get("R2ET_SHARED")
    return Path(env) if env else REPO_ROOT.parent / "shared"


def default_cache() -> Path:
    env = os.environ.get("R2ET_CACHE")
    return Path(env) if env else REPO_ROOT / ".cache"


def archive_dir(shared: Path) -> Path:
    return Path(shared) / "data" / "motions" / "bandai-namco"


@dataclass(frozen=True)
class Clip:
    split: str
    path: Path

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def content(self) -> str:
        """Motion content from the file name, e.g. ``walk-turn-left``."""
        parts = self.name.split("_")
        return parts[1] if len(parts) > 2 else ""

    @property
    def style(self) -> str:
        parts = self.name.split("_")
        return parts[2] if len(parts) > 3 else ""


def unpack(shared: Path, cache: Path, split: str) -> Path:
    """Unpack one archive (once: a stamp records the archive's size and time) and return the
    folder holding its BVH files."""
    archive = archive_dir(shared) / ARCHIVES[split]
    if not archive.is_file():
        raise FileNotFoundError(f"{archive} not found (set R2ET_SHARED to the shared folder)")
    out = Path(cache) / "bandai" / archive.name.split(".")[0]
    stamp = out / ".unpacked"
    want = json.dumps({"size": archive.stat().st_size, "mtime": int(archive.stat().st_mtime)})
    if stamp.is_file() and stamp.read_text() == want:
        return out
    out.mkdir(parents=True, exist_ok=True)
    with tarfile.open(archive, "r:xz") as tar:
        for member in tar:
            if member.isfile() and member.name.endswith(".bvh"):
                (out / Path(member.name).name).write_bytes(tar.extractfile(member).read())
    stamp.write_text(want)
    return out


def unpack_member(shared: Path, cache: Path, split: str, name: str) -> Path:
    """Extract a single clip of an archive into the cache (without unpacking the rest)."""
    folder = Path(cache) / "bandai" / ARCHIVES[split].split(".")[0]
    out = folder / name
    if (folder / ".unpacked").is_file() or out.is_file():
        if out.is_file():
            return out
    archive = archive_dir(shared) / ARCHIVES[split]
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(archive, "r:xz") as tar:
        for member in tar:
            if member.isfile() and Path(member.name).name == name:
                tmp = out.with_suffix(".part")
                tmp.write_bytes(tar.extractfile(member).read())
                tmp.replace(out)
                return out
    raise FileNotFoundError(f"{name} is not in {archive.name}")


def clips(shared: Path, cache: Path, splits=("train", "val"), limit: int | None = None) -> list[Clip]:
    """All clips of the given splits (sorted by name; ``limit`` keeps the first N per split)."""
    out = []
    for split in splits:
        folder = unpack(shared, cache, split)
        paths = sorted(folder.glob("*.bvh"))
        out.extend(Clip(split, p) for p in (paths[:limit] if limit else paths))
    return out
