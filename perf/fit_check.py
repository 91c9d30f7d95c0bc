"""How near the fitted performer body (core/performer_body.py) lands to a real body: every bundled
character's skeleton gets the nearest template fitted to it, compared vertex by vertex with the
character's own mesh (the cast and the templates share anny's topology). Prints the median and
90th percentile vertex distance (cm) per character; the templates themselves fit exactly.

    .venv/bin/python perf/fit_check.py

Reads the characters through the one data path (evaluation.cli loaders, cached by the dataset
builder) and the templates from models/performer_bodies.npz.
"""
from __future__ import annotations

import sys

import numpy as np

import _env  # Blender user folder, cache, sys.path (perf/_env.py)  # noqa: F401


def main() -> int:
    from r2et_blender.core import performer_body as PB
    from r2et_blender.evaluation import cli
    from r2et_blender.paths import REPO_ROOT

    templates = PB.load_templates(REPO_ROOT / "models" / "performer_bodies.npz")
    for bc in cli.load_file_characters(cli.bundled_characters("all")):
        ch = bc.character
        fitted, name = PB.fitted_performer(templates, ch.offsets)
        if len(fitted.vertices) != len(ch.vertices):
            print(f"{ch.name:16s} other topology: skipped")
            continue
        err = np.linalg.norm(fitted.vertices - ch.vertices, axis=1) * 100
        print(f"{ch.name:16s} template {name:14s} median {np.median(err):4.1f} cm  p90 {np.percentile(err, 90):4.1f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
