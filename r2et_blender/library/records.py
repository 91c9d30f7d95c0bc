"""What makes a library task idempotent: content hashes, the task key, output names, sidecar records.

A task is one (clip, character) pair under one set of settings. Its key is the SHA-256 of the
clip's bytes, the character file's bytes, the resolved method, the R²ET weights' bytes (for an
R²ET method), the balance settings, the sampling rate, the output format and ``copy_extras``.
The output is ``OUT/<clip>__<character>.<key[:16]>.<format>`` and beside it a sidecar record
``<same name>.json`` (written last, atomically) that repeats the inputs' hashes and settings and
holds the task's result. A task counts as done when its output and its record with the same key
exist, so a rerun skips it; a changed input gives a new key, a new name, and the task runs again
(the outputs of the pair's older keys are removed once the new one is written). Paths are not
part of the key: a library moved to another folder or machine is still done.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

RECORD_FORMAT = "r2et-library-record"
RECORD_VERSION = 1
KEY_CHARS = 16
"""Hex digits of the key in an output's name (64 bits: no collision in any real library)."""
_CHUNK = 1 << 20


def file_hash(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Settings:
    """Everything besides the two files that changes a task's output (the same for all tasks)."""

    method: str
    """The resolved method name (``auto`` already resolved on the client)."""
    fps: float | None
    format: str
    copy_extras: bool = True
    backend: str | None = None
    weights: str | None = None
    """``--weights`` as given (a path the workers can read), None: the bundled weights."""
    weights_hash: str | None = None
    """SHA-256 of the weights file the method reads; None for a method without weights."""
    balance: dict | None = None
    """``BalanceSpec`` as a dict (label, strength, joints) or None: the method's own blend."""

    def keyed(self) -> dict:
        """The fields that enter the key (``weights`` is a path: its hash enters instead)."""
        d = asdict(self)
        d.pop("weights")
        return d


@dataclass(frozen=True)
class Task:
    """One (clip, character) pair to retarget; picklable, sent to a dask worker."""

    clip: str
    character: str
    clip_hash: str
    character_hash: str
    settings: Settings
    out_dir: str
    key: str = field(init=False)

    def __post_init__(self) -> None:
        blob = json.dumps({"clip": self.clip_hash, "character": self.character_hash,
                           "settings": self.settings.keyed()}, sort_keys=True)
        object.__setattr__(self, "key", hashlib.sha256(blob.encode()).hexdigest())

    @property
    def pair(self) -> str:
        """``clip × character`` (the file names), for messages."""
        return f"{Path(self.clip).name} × {Path(self.character).name}"

    @property
    def output(self) -> Path:
        return Path(self.out_dir) / (f"{Path(self.clip).stem}__{Path(self.character).stem}."
                                     f"{self.key[:KEY_CHARS]}.{self.settings.format}")

    @property
    def record_path(self) -> Path:
        return self.output.with_name(self.output.name + ".json")


def record_for(task: Task, result: dict) -> dict:
    """The sidecar record of a finished task."""
    return {"format": RECORD_FORMAT, "version": RECORD_VERSION, "key": task.key,
            "clip": {"path": task.clip, "sha256": task.clip_hash},
            "character": {"path": task.character, "sha256": task.character_hash},
            "settings": asdict(task.settings), "output": task.output.name, "result": result}


def write_record(task: Task, result: dict) -> Path:
    """Write the sidecar record atomically (a crash leaves no record, so the task is redone)."""
    path = task.record_path
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record_for(task, result), indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_record(path: Path) -> dict | None:
    """A sidecar record, or None when it is missing, unreadable or of another format."""
    try:
        rec = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != RECORD_FORMAT or rec.get("version") != RECORD_VERSION:
        return None
    return rec


def done_result(task: Task) -> dict | None:
    """The stored result when ``task`` is done (its output and a record of its key exist)."""
    if not task.output.is_file():
        return None
    rec = read_record(task.record_path)
    if rec is None or rec.get("key") != task.key:
        return None
    return rec.get("result")


def stale_outputs(task: Task) -> list[Path]:
    """Outputs and records of the same (clip, character) pair made with another key (older
    inputs or settings), found through their records."""
    out = []
    prefix = f"{Path(task.clip).stem}__{Path(task.character).stem}."
    for rec_path in Path(task.out_dir).glob(f"{glob.escape(prefix)}*.json"):
        rec = read_record(rec_path)
        if rec is None or rec.get("key") == task.key:
            continue
        if rec["clip"]["path"] != task.clip or rec["character"]["path"] != task.character:
            continue
        out.append(rec_path)
        output = rec_path.with_name(rec.get("output", ""))
        if rec.get("output") and output.is_file():
            out.append(output)
    return out
