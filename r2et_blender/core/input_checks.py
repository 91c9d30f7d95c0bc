"""Checks of the user's paths and options before any work (bpy-free, cheap).

Why here: a run must refuse bad input with one clear line *before* it imports, retargets or
writes anything, so that a refusal costs nothing and never touches the user's files. The
command line, the batch and the fuzz tests use these functions; the Blender layer only calls
them.

- :func:`refuse_collisions`: no output may resolve to an input (the same file through a
  symlink, a hard link, ``..`` or another letter case on a case-insensitive file system), and
  no two outputs of a batch may be the same file.
- :func:`check_writable`: the output's folder exists (or can be created) and accepts a new
  file; an existing output is a file that can be opened for writing. Nothing is left behind.
- :func:`check_source_path`: an input is an existing file, not a folder.
- :func:`check_fps`: a sampling rate is a finite number of frames per second in (0, 1000].
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

from .errors import FileFormatError

MAX_FPS = 1000.0
"""Highest ``--fps`` accepted (frames per second); far above any motion capture rate."""


class UsageError(ValueError):
    """A bad option or path given by the user (exit code 2 on the command line)."""


def _key(path: Path) -> str:
    """A comparison key of a path that may not exist: the real path of its nearest existing
    ancestor (symlinks and ``..`` resolved) plus the rest, case-folded (so two names that only
    differ in case, one file on a case-insensitive file system, compare equal)."""
    return os.path.normcase(os.path.realpath(os.fspath(path))).casefold()


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are the same file (existing: same device and inode, which covers
    symlinks, hard links and case-insensitive file systems; else by :func:`_key`)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return _key(a) == _key(b)


def companion_files(path: Path) -> list[Path]:
    """Files that reading or writing ``path`` also involves: a .gltf's buffers and images
    (relative URIs of its JSON; unreadable JSON gives none)."""
    if path.suffix.lower() != ".gltf" or not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    out = []
    for key in ("buffers", "images"):
        for item in data.get(key, []) if isinstance(data, dict) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and ":" not in uri:
                out.append(path.parent / uri)
    return out


def output_files(out: Path) -> list[Path]:
    """The files a write of ``out`` creates: itself, and a .gltf's ``.bin`` next to it."""
    return [out, out.with_suffix(".bin")] if out.suffix.lower() == ".gltf" else [out]


def refuse_collisions(outputs: Sequence[Path], inputs: Iterable[Path]) -> None:
    """Raise :class:`UsageError` when an output would overwrite an input or another output.

    ``inputs``: every file the run reads (sources, target, mapping / balance / weights files).
    """
    inputs = [Path(p) for p in inputs if p is not None]
    readable = [*inputs, *(c for p in inputs for c in companion_files(p))]
    seen: dict[str, Path] = {}
    for out in outputs:
        for written in output_files(Path(out)):
            for inp in readable:
                if same_file(written, inp):
                    what = "is" if written == Path(out) else f"would write {written.name}, which is"
                    raise UsageError(f"--out {out} {what} the input file '{inp}'; "
                                     "choose another output so that the input is kept")
            key = _key(written)
            if key in seen:
                raise UsageError(f"several sources would write the same output file '{written}'; "
                                 "put {source} in --out or use a folder")
            seen[key] = written


def _nearest_existing(folder: Path) -> Path:
    p = folder
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(out: Path) -> None:
    """Raise :class:`FileFormatError` (naming ``out``) unless ``out`` can be written: checked by
    creating and removing a probe file in its folder (permission bits alone do not tell, e.g.
    for root or a read-only file system). Folders that do not exist yet are not created here."""
    out = Path(out)
    if out.is_dir():
        raise FileFormatError(f"{out}: is a folder; give a file name (or put the folder in --out for a batch)")
    folder = out.parent if str(out.parent) else Path(".")
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise FileFormatError(f"{out}: cannot create the folder '{folder}': '{base}' is a file")
    try:
        fd, probe = tempfile.mkstemp(prefix=".r2et_probe_", dir=base)
    except OSError as exc:
        raise FileFormatError(f"{out}: the folder '{base}' is not writable ({exc.strerror or exc})") from None
    os.close(fd)
    os.remove(probe)
    if out.exists():
        try:
            with open(out, "ab"):  # opened for writing, nothing written (contents and mtime kept)
                pass
        except OSError as exc:
            raise FileFormatError(f"{out}: cannot be overwritten ({exc.strerror or exc})") from None


def check_source_path(path: Path, what: str = "motion") -> None:
    """Raise :class:`FileFormatError` unless ``path`` is an existing file."""
    path = Path(path)
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not a {what} file")
    if not path.exists():
        raise FileFormatError(f"{path}: no such file")
    if not path.is_file():
        raise FileFormatError(f"{path}: is not a regular file")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def check_fps(value) -> float | None:
    """``--fps``: None (the source's rate) or a finite rate in (0, :data:`MAX_FPS`] frames per
    second; raises :class:`UsageError` otherwise."""
    if value is None:
        return None
    try:
        fps = float(value)
    except (TypeError, ValueError):
        raise UsageError(f"--fps must be a number of frames per second, got '{value}'") from None
    if not (math.isfinite(fps) and 0.0 < fps <= MAX_FPS):
        raise UsageError(f"--fps must be a positive number of frames per second up to {MAX_FPS:g}, got {value}")
    return fps


_BLEND_MAGICS = (b"BLENDER", b"\x28\xb5\x2f\xfd", b"\x1f\x8b")
"""A .blend starts with BLENDER, or is zstd / gzip compressed."""


def check_signature(path: Path) -> None:
    """Raise :class:`FileFormatError` when the first bytes of an .fbx, .glb, .gltf or .blend
    file are not those of that format (random bytes, a renamed file): Blender's importers
    would fail on it with a traceback. BVH files are checked in full by :mod:`.bvh_check`."""
    path = Path(path)
    suffix = path.suffix.lower()
    with open(path, "rb") as f:
        head = f.read(4096)
    if not head:
        raise FileFormatError(f"{path.name}: the file is empty")
    if suffix == ".fbx":
        if head.startswith(b"Kaydara FBX Binary"):
            return
        if b"FBXHeaderExtension" in head or head.lstrip().startswith(b"; FBX"):
            raise FileFormatError(f"{path.name}: an ASCII FBX file; Blender imports binary FBX only "
                                  "(export it again as binary FBX)")
        raise FileFormatError(f"{path.name}: not an FBX file (no binary FBX header)")
    if suffix == ".glb":
        if head[:4] != b"glTF":
            raise FileFormatError(f"{path.name}: not a glTF binary file (no glTF header)")
        if len(head) < 12 or int.from_bytes(head[4:8], "little") != 2:
            raise FileFormatError(f"{path.name}: not a glTF 2.0 binary file")
        return
    if suffix == ".gltf":
        if not head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{"):
            raise FileFormatError(f"{path.name}: not a glTF file (no JSON object)")
        return
    if suffix == ".blend" and not head.startswith(_BLEND_MAGICS):
        raise FileFormatError(f"{path.name}: not a .blend file (no Blender header)")
