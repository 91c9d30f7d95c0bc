"""Write ``models/performer_bodies.npz``: the body templates that
:mod:`r2et_blender.core.performer_body` fits to a skeleton-only performer (a BVH motion).

Usage (needs ``bpy``)::

    python -m r2et_blender.assets.performer_templates [--out models/performer_bodies.npz]

The templates are the bundled cast's two bodies of average build (``average_man`` and
``average_woman``, training characters, CC0-1.0 like the whole cast), read through the project's
scene reader like every other character: canonical T-pose offsets, vertices and skin weights
(their four largest per vertex). No faces: the fitted body is only used to find contacts.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core import performer_body
from ..paths import CHARACTERS_DIR, REPO_ROOT

TEMPLATES = ("average_man", "average_woman")
DEFAULT_OUT = REPO_ROOT / "models" / "performer_bodies.npz"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m r2et_blender.assets.performer_templates", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--characters", type=Path, default=CHARACTERS_DIR, help="folder of the bundled cast")
    args = ap.parse_args(argv)
    from ..dataset.characters import read_character_file

    templates = []
    for name in TEMPLATES:
        ch = read_character_file(args.characters / f"{name}.glb")
        templates.append(performer_body.BodyTemplate(name, ch.offsets, ch.vertices, ch.weights))
    path = performer_body.save_templates(templates, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB): " + ", ".join(
        f"{t.name} ({len(t.vertices)} vertices, height {t.height:.3f} m)" for t in templates))
    return 0


if __name__ == "__main__":
    sys.exit(main())
