"""The library's tasks from the command line: clips × characters (or a manifest of pairs) and the
settings, checked before any worker starts (ValueError / R2ETError, one line).

``--motions`` / ``--characters`` take files, folders (every file of a known suffix inside, at any
depth, sorted) and glob patterns (``**`` matches folders). A manifest is a CSV file with a
``clip,character`` header or a JSON list of ``[clip, character]`` pairs; its relative paths are
relative to the manifest's folder.
"""
from __future__ import annotations

import csv
import glob
import json
from pathlib import Path

from .records import Settings, Task, file_hash

MOTION_SUFFIXES = (".bvh", ".fbx", ".glb", ".gltf", ".blend")
CHARACTER_SUFFIXES = (".fbx", ".glb", ".gltf", ".blend", ".bvh")


def expand(items, suffixes: tuple[str, ...], what: str) -> list[Path]:
    """Files named by ``items`` (files, folders, globs), without repeats, in the given order."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in suffixes)
        elif p.is_file():
            found = [p]
        elif glob.has_magic(str(item)):
            found = sorted(Path(f) for f in glob.glob(str(item), recursive=True)
                           if Path(f).is_file() and Path(f).suffix.lower() in suffixes)
        else:
            raise ValueError(f"{what} {item}: no such file or folder")
        if not found:
            raise ValueError(f"{what} {item}: no {'/'.join(suffixes)} file there")
        out.extend(found)
    seen, unique = set(), []
    for f in out:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(r)
    return unique


def read_manifest(path: Path) -> list[tuple[Path, Path]]:
    """(clip, character) pairs of a manifest file (see the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"--manifest {path.name}: cannot read it ({exc.strerror or exc})") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ValueError(f"--manifest {path.name}: not valid JSON ({exc})".splitlines()[0]) from None
        if not isinstance(data, list) or not all(isinstance(p, list) and len(p) == 2 for p in data):
            raise ValueError(f"--manifest {path.name}: expected a list of [clip, character] pairs")
        pairs = [(str(a), str(b)) for a, b in data]
    else:
        rows = list(csv.DictReader(text.splitlines()))
        if not rows or not {"clip", "character"} <= set(rows[0]):
            raise ValueError(f"--manifest {path.name}: expected a CSV file with a 'clip,character' header")
        pairs = [(r["clip"].strip(), r["character"].strip()) for r in rows if r["clip"].strip()]
    base = path.resolve().parent
    out = []
    for clip, char in pairs:
        c, h = (Path(p) if Path(p).is_absolute() else base / p for p in (clip, char))
        for f in (c, h):
            if not f.is_file():
                raise ValueError(f"--manifest {path.name}: no such file {f}")
        out.append((c.resolve(), h.resolve()))
    return out


def pairs_from(motions, characters, manifest, out_dir: Path) -> list[tuple[Path, Path]]:
    """The (clip, character) pairs: the manifest's, else the cross product in the given order.
    Files inside ``out_dir`` are never inputs (a library's outputs in a folder it reads)."""
    if manifest is not None:
        if motions or characters:
            raise ValueError("--manifest names the pairs: give it without --motions/--characters")
        pairs = read_manifest(manifest)
    else:
        if not motions or not characters:
            raise ValueError("give --motions and --characters, or --manifest")
        out = Path(out_dir).resolve()

        def outside(files):
            return [f for f in files if out not in f.parents]

        clips = outside(expand(motions, MOTION_SUFFIXES, "--motions"))
        chars = outside(expand(characters, CHARACTER_SUFFIXES, "--characters"))
        pairs = [(c, h) for h in chars for c in clips]  # character-major: a worker's cache stays warm
    names: dict[tuple[str, str], tuple[Path, Path]] = {}
    unique, seen = [], set()
    for c, h in pairs:
        other = names.setdefault((c.stem, h.stem), (c, h))
        if other == (c, h):
            if (c, h) not in seen:  # a manifest may name a pair twice
                seen.add((c, h))
                unique.append((c, h))
        else:
            raise ValueError(f"{other[0]} × {other[1]} and {c} × {h} would write outputs of the same name; "
                             "rename one of the files")
    if not unique:
        raise ValueError("the library is empty")
    return unique


def make_tasks(pairs, settings: Settings, out_dir: Path) -> list[Task]:
    """The tasks, each file hashed once (clips and characters are read on this machine)."""
    hashes: dict[Path, str] = {}

    def h(p: Path) -> str:
        if p not in hashes:
            hashes[p] = file_hash(p)
        return hashes[p]

    return [Task(str(c), str(ch), h(c), h(ch), settings, str(Path(out_dir).resolve())) for c, ch in pairs]
