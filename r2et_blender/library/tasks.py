"""The worker side of ``library``: one (clip, character) task in a dask worker process.

Each worker process holds one bpy (Blender is not thread-safe, so a process lock serialises
tasks should a worker run several threads). A character is prepared once per worker: the first
task that needs it imports the file into an empty scene and reads its body once (a bad character
fails there, with its own error), then saves that scene as a .blend in the worker's local folder;
every later task of that character opens the snapshot (much cheaper than an FBX/glTF import) and
imports its clip. The retarget itself is the command line's :func:`r2et_blender.cli.retarget_file`,
so a library output equals what ``retarget`` writes for the same files and settings.
"""
from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from .records import Task, write_record

_LOCK = threading.Lock()
_CHARACTERS: dict[str, tuple[Path, str]] = {}
"""Character file hash → (snapshot .blend, armature name), per worker process."""
_CONFIGURED: list = []
"""The (backend, weights) pair the R²ET methods were last registered with in this process."""


class TaskFailed(Exception):
    """A task's one-line error (a plain exception: it travels back from the worker pickled)."""


def _local_dir() -> Path:
    """The dask worker's own scratch folder (removed with the worker), else a temporary one."""
    try:
        from distributed import get_worker

        return Path(get_worker().local_directory)
    except (ImportError, ValueError):
        return Path(tempfile.gettempdir())


def _unshadow_bpy() -> None:
    """Drop Blender's script folders from ``sys.path`` before this process imports bpy: a worker
    spawned by a process that had imported bpy (a test) inherits them, and their ``bpy/`` (the
    Python half of the module, which needs Blender's ``_bpy``) would shadow the real module.
    Importing bpy puts them back."""
    if "bpy" in sys.modules:
        return
    sys.path[:] = [p for p in sys.path if not ("bpy" in Path(p).parts and "scripts" in Path(p).parts)]


def _configure(settings) -> None:
    """Register R²ET with the task's backend and weights once per process (``--backend`` /
    ``--weights`` as the command line handles them)."""
    from .. import cli

    wanted = (settings.backend, settings.weights)
    if _CONFIGURED == [wanted]:
        return
    cli._set_backend(settings.backend, Path(settings.weights) if settings.weights else None, settings.method)
    _CONFIGURED[:] = [wanted]


def _character(task: Task) -> tuple[Path, str]:
    """The snapshot of the prepared character (see the module docstring)."""
    cached = _CHARACTERS.get(task.character_hash)
    if cached is not None and cached[0].is_file():
        return cached
    import bpy

    from .. import cli
    from ..blender import file_io, scene_reader

    path = Path(task.character)
    with file_io.quiet_output(True):
        arm = cli._load_target(file_io, path, None)
    scene_reader.read_character(arm)
    folder = _local_dir() / "r2et_characters"
    folder.mkdir(parents=True, exist_ok=True)
    snapshot = folder / f"{task.character_hash[:16]}.blend"
    with file_io.quiet_output(True):
        bpy.ops.wm.save_as_mainfile(filepath=str(snapshot), copy=True)
    _CHARACTERS[task.character_hash] = (snapshot, arm.name)
    return snapshot, arm.name


def _open_character(snapshot: Path, name: str):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(snapshot), load_ui=False)
    return bpy.data.objects[name]


def _readout_fields(report) -> dict:
    """Penetration (%) and contact (cm), Copy and result, from the report's readout."""
    ro = report.info.get("readout")
    out = {"penetration_copy": None, "penetration": None, "contact_copy": None, "contact": None}
    if ro:
        out.update(penetration_copy=ro["copy"]["penetration_pct"], penetration=ro["result"]["penetration_pct"],
                   contact_copy=ro["copy"]["contact_cm"], contact=ro["result"]["contact_cm"])
    return out


def run_task(task: Task) -> dict:
    """Retarget ``task.clip`` onto ``task.character``, write the output and its record; returns
    the result (method, frames, seconds of this task, readout, summary line). Raises
    :class:`TaskFailed` with one line on any failure (dask retries it once)."""
    with _LOCK:
        try:
            return _run(task)
        except Exception as exc:  # noqa: BLE001  (one line back to the client, never a traceback)
            from ..cli import _one_line

            raise TaskFailed(_one_line(exc)) from None


def _run(task: Task) -> dict:
    from .. import cli
    from ..cli_balance import BalanceSpec
    from ..core.methods import get_method
    from ..r2et.variants import R2ET_VARIANTS

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _unshadow_bpy()
    t0 = time.perf_counter()
    s = task.settings
    _configure(s)
    snapshot, name = _character(task)
    spec = BalanceSpec(**s.balance) if s.balance is not None else None
    r2et_method = get_method(s.method) if s.method in R2ET_VARIANTS else None
    out = task.output
    out.parent.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    report = cli.retarget_file(Path(task.clip), out, lambda: _open_character(snapshot, name), method=s.method,
                               fps=s.fps, copy_extras=s.copy_extras, spec=spec, r2et_method=r2et_method,
                               notes=notes, readout=True)
    result = {"method": report.method, "frames": report.frames, "seconds": round(time.perf_counter() - t0, 3),
              **_readout_fields(report), "summary": report.summary(), "notes": notes}
    write_record(task, result)
    return result
