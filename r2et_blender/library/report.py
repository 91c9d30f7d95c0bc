"""The results table of a ``library`` run: ``OUT/results.csv`` and ``OUT/results.md``.

One row per task of the library, in the order of the clips and characters given: the clip, the
character, the status (``done``: ran now; ``skipped``: done by an earlier run, its values from
the record; ``failed``), the method, frames written, the task's seconds (on its worker, character
preparation included the first time), the readout's penetration (% of frames, Copy and result) and
hand contact (cm, Copy and result), the output's name and the error of a failed task.
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

COLUMNS = ("clip", "character", "status", "method", "frames", "seconds", "penetration_copy", "penetration",
           "contact_copy", "contact", "output", "error")


def row(task, status: str, result: dict | None = None, error: str = "") -> dict:
    """A table row of ``task`` (a :class:`.records.Task`)."""
    r = dict.fromkeys(COLUMNS, "")
    r.update(clip=Path(task.clip).name, character=Path(task.character).name, status=status, error=error)
    if result is not None:
        r.update({k: result.get(k) for k in COLUMNS if k in result})
        r["output"] = task.output.name
    return r


def _cell(value) -> str:
    if value is None or value == "":
        return ""
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return str(value).replace("|", "\\|")


def _pair(a, b) -> str:
    if _cell(a) == "" and _cell(b) == "":
        return ""
    return f"{_cell(a) or 'n/a'} → {_cell(b) or 'n/a'}"


def markdown(rows: list[dict]) -> str:
    """The table as Markdown (readout columns as ``Copy → result``)."""
    head = ("clip", "character", "status", "method", "frames", "seconds", "penetration % (Copy → result)",
            "contact cm (Copy → result)", "error")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = (r["clip"], r["character"], r["status"], r["method"], r["frames"], r["seconds"],
                 _pair(r["penetration_copy"], r["penetration"]), _pair(r["contact_copy"], r["contact"]), r["error"])
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(out_dir: Path, rows: list[dict]) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.md`` into ``out_dir`` (each atomically)."""
    out_dir = Path(out_dir)
    csv_path, md_path = out_dir / "results.csv", out_dir / "results.md"
    tmp = csv_path.with_name(csv_path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows({k: "" if r.get(k) is None else r.get(k) for k in COLUMNS} for r in rows)
    os.replace(tmp, csv_path)
    tmp = md_path.with_name(md_path.name + ".tmp")
    tmp.write_text(markdown(rows), encoding="utf-8")
    os.replace(tmp, md_path)
    return csv_path, md_path
