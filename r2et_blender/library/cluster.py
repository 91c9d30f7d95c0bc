"""Running the library's tasks on ``dask.distributed``: a ``LocalCluster`` of worker processes
(one bpy each, one thread each) or an existing scheduler (``--scheduler tcp://HOST:8786``).

Dask does the scheduling, the retry (each task is submitted with ``retries=1``: a failing task
runs once more, possibly on another worker, before it counts as failed) and the recovery from a
worker that dies. The client keeps at most :func:`window` tasks in flight, so its memory and the
scheduler's stay bounded however large the library is (tasks carry paths, never clip data).
"""
from __future__ import annotations

import contextlib
import logging
from typing import Callable, Iterable

from ..core.optional import require

PURPOSE = "r2et library"


def _distributed():
    return require("distributed", "cluster", PURPOSE)


@contextlib.contextmanager
def client(scheduler: str | None, workers: int):
    """A dask Client: connected to ``scheduler`` or to a new LocalCluster of ``workers``
    processes with one thread each (Blender is not thread-safe; torch and BLAS use one thread)."""
    distributed = _distributed()
    if scheduler:
        with distributed.Client(scheduler, timeout="30s") as c:
            yield c
        return
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR, env=env) as cluster, \
            distributed.Client(cluster) as c:
        yield c


def window(c) -> int:
    """Tasks in flight at once: four per worker thread (at least 8), so that no worker waits."""
    return max(8, 4 * sum(c.nthreads().values()))


def run(c, fn: Callable, tasks: Iterable, on_done: Callable) -> None:
    """Submit ``fn(task)`` for every task (``retries=1``), at most :func:`window` at a time, and
    call ``on_done(task, result, error)`` as each finishes (``error``: the task's one-line error
    after its retry, else None)."""
    distributed = _distributed()
    todo = iter(tasks)
    futures = {}
    done = distributed.as_completed()

    def submit() -> bool:
        task = next(todo, None)
        if task is None:
            return False
        f = c.submit(fn, task, key=f"r2et-{task.output.name}", retries=1)
        futures[f.key] = task
        done.add(f)
        return True

    for _ in range(window(c)):
        if not submit():
            break
    for f in done:
        task = futures.pop(f.key)
        try:
            result, error = f.result(), None
        except Exception as exc:  # noqa: BLE001  (a failed task is reported, never stops the others)
            text = str(exc).strip().splitlines()
            result, error = None, (text[0] if text else type(exc).__name__)
        f.release()
        on_done(task, result, error)
        submit()
