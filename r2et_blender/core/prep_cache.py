"""Per-character preparation kept on disk between runs (bpy-free).

Building a character's contact geometry (convex part hulls, region samples:
:func:`.contact_features.geometry`) takes most of a second, and a command-line ``retarget`` is
a new process per clip, so an in-memory cache alone does not help it. Results are stored as
``.npz`` files (no pickles) under :func:`directory`, named by a hash of everything they are
computed from (the arrays' dtypes, shapes and bytes) and of :data:`FORMAT_VERSION`: a changed
mesh, skeleton or weights is another file, and a file of an older code version is never read.
A missing, unreadable or corrupt file is ignored (the result is rebuilt and written again);
a cache folder that cannot be written only costs the rebuild next time.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

FORMAT_VERSION = 7
"""Bumped whenever what is cached, or how it is computed, changes."""
_directory: Path | None = None


def set_directory(path) -> None:
    """Use ``path`` for the cache (the add-on: its extension user folder); None: the default."""
    global _directory
    _directory = None if path is None else Path(path)


def directory() -> Path:
    """The cache folder: the one set by :func:`set_directory`, else
    ``$XDG_CACHE_HOME/r2et-blender/prep`` (default ``~/.cache``)."""
    if _directory is not None:
        return _directory
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "r2et-blender" / "prep"


def content_key(kind: str, *arrays) -> str:
    """A hex digest of ``kind``, :data:`FORMAT_VERSION` and the arrays' dtypes, shapes and bytes."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f"{kind}/{FORMAT_VERSION}".encode())
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def path_for(kind: str, key: str) -> Path:
    return directory() / f"{kind}-{key}.npz"


def load(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``key``, or None (none stored, or the file is unreadable)."""
    path = path_for(kind, key)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except Exception:  # noqa: BLE001  (missing, truncated or foreign file: rebuild)
        return None


def store(kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` under ``key`` atomically (a temporary file renamed into place); a folder
    that cannot be written is ignored."""
    path = path_for(kind, key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        pass


def cached(kind: str, inputs: tuple, build, to_arrays, from_arrays):
    """``build()``'s result for ``inputs`` (arrays), from the cache when stored there: a stored
    file that ``from_arrays`` cannot read back is rebuilt and rewritten."""
    key = content_key(kind, *inputs)
    stored = load(kind, key)
    if stored is not None:
        try:
            return from_arrays(stored)
        except (KeyError, ValueError, TypeError, IndexError):
            pass
    result = build()
    store(kind, key, to_arrays(result))
    return result
