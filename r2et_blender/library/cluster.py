"""Running the library's tasks on ``dask.distributed``: a ``LocalCluster`` of worker processes
(one bpy each, one thread each) or an existing scheduler (``--scheduler tcp://HOST:8786``).

Dask does the scheduling, the retry (each task is submitted with ``retries=1``: a failing task
runs once more, possibly on another worker, before it counts as failed) and the recovery from a
worker that dies. The client keeps at most :func:`window` tasks in flight, so its memory and the
scheduler's stay bounded however large the library is (tasks carry paths, never clip data).

Tasks go to workers by character (:func:`plan`): preparing a character (importing its file,
reading its body) costs a worker about as much as a task, and a worker prepares each character
it meets once, so spreading one character's clips over every worker would prepare it on every
worker. The preference is loose: a busy, lost or added worker still gets or steals tasks.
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


def plan(tasks: list, workers: list[str]) -> list[tuple[object, str | None]]:
    """``(task, preferred worker)`` in submission order. The tasks, grouped by character (in the
    order characters first appear), are cut into one contiguous run per worker of as equal
    length as possible, so each worker meets few characters and all get the same number of
    tasks; the runs are then interleaved (first of each worker, second of each, ...) so that the
    client's bounded window keeps every worker busy from the start. With one worker (or none
    known) the tasks come grouped by character and without a preference."""
    order: dict[str, int] = {}
    for t in tasks:
        order.setdefault(t.character_hash, len(order))
    grouped = sorted(tasks, key=lambda t: order[t.character_hash])  # stable: clip order kept
    if len(workers) < 2:
        return [(t, None) for t in grouped]
    n, k = len(grouped), len(workers)
    cuts = [round(i * n / k) for i in range(k + 1)]
    runs = [[(t, workers[i]) for t in grouped[cuts[i]:cuts[i + 1]]] for i in range(k)]
    return [run[j] for j in range(max(map(len, runs))) for run in runs if j < len(run)]


def run(c, fn: Callable, tasks: Iterable, on_done: Callable) -> None:
    """Submit ``fn(task)`` for every task (``retries=1``) in :func:`plan`'s order and with its
    preferred worker, at most :func:`window` at a time, and
    call ``on_done(task, result, error)`` as each finishes (``error``: the task's one-line error
    after its retry, else None)."""
    distributed = _distributed()
    todo = iter(plan(list(tasks), sorted(c.scheduler_info().get("workers", {}))))
    futures = {}
    done = distributed.as_completed()

    def submit() -> bool:
        task, home = next(todo, (None, None))
        if task is None:
            return False
        where = {"workers": [home], "allow_other_workers": True} if home else {}
        f = c.submit(fn, task, key=f"r2et-{task.output.name}", retries=1, **where)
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
