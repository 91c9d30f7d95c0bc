"""One ``library`` run on the client: skip what is done, run the rest on dask, report.

The progress bar (``retarget``'s: tqdm, or plain ``[i/n]`` lines without it) counts every task
of the library, the skipped ones first. A line per finished task (its report's summary, or
``error: clip × character: message``), one summary line at the end, and the results table
(:mod:`.report`) rewritten once the run ends, whatever happened.
"""
from __future__ import annotations

from pathlib import Path

from . import cluster, records, report


def _summary(rows: list[dict]) -> str:
    """``5 of 6 done (2 skipped), 1 failed: bad.bvh × hero.glb``."""
    ok = [r for r in rows if r["status"] != "failed"]
    skipped = sum(r["status"] == "skipped" for r in rows)
    failed = [f"{r['clip']} × {r['character']}" for r in rows if r["status"] == "failed"]
    line = f"{len(ok)} of {len(rows)} done" + (f" ({skipped} skipped)" if skipped else "")
    return line + (f", {len(failed)} failed: {', '.join(failed)}" if failed else "")


def run_library(tasks: list, out_dir: Path, *, scheduler: str | None, workers: int, resume: bool = True,
                quiet: bool = False, stream=None) -> int:
    """Run ``tasks`` (:class:`.records.Task`); returns the exit code (1 when a task failed)."""
    from ..cli import _Progress
    from .tasks import run_task

    rows: dict[str, dict] = {}
    pending = []
    for t in tasks:
        done = records.done_result(t) if resume else None
        if done is not None:
            rows[t.output.name] = report.row(t, "skipped", done)
        else:
            pending.append(t)
    progress = _Progress(len(tasks), stream, enabled=not quiet)
    if rows and not quiet:
        progress.write(f"{len(rows)} of {len(tasks)} tasks done already: skipped")
    progress.done += len(rows)
    if progress.bar is not None:
        progress.bar.update(len(rows))

    def finished(task, result, error) -> None:
        if error is None:
            rows[task.output.name] = report.row(task, "done", result)
            for stale in records.stale_outputs(task):
                stale.unlink(missing_ok=True)
            if not quiet:
                progress.write(f"{task.pair}: {result['summary']} -> {task.output.name}")
        else:
            rows[task.output.name] = report.row(task, "failed", error=error)
            progress.write(f"error: {task.pair}: {error}")
        progress.update(task.pair)

    lost = None
    try:
        if pending:
            with cluster.client(scheduler, min(workers, len(pending))) as c:
                cluster.run(c, run_task, pending, finished)
    except (OSError, TimeoutError) as exc:  # no scheduler there, or the cluster went away
        text = str(exc).strip().splitlines()
        lost = f"error: dask: {text[0] if text else type(exc).__name__}"
    finally:
        progress.close()
        table = [rows[t.output.name] for t in tasks if t.output.name in rows]
        if table:
            report.write_tables(out_dir, table)
    if lost:
        print(f"{lost} ({len(table)} of {len(tasks)} tasks reported in {out_dir / 'results.csv'})", file=stream)
        return 1
    if not quiet:
        print(f"{_summary(table)}; results: {out_dir / 'results.csv'} and results.md", file=stream)
    return 1 if any(r["status"] == "failed" for r in table) else 0
