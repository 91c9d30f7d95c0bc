"""Where the project's files are: the package directory and, in a checkout or a pip install from
one, the repository around it (the manifest, ``models/``, the bundled characters, the dataset
cache). An installed Blender extension has only :data:`PACKAGE_DIR` (with its ``models/``)."""
from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
"""The ``r2et_blender`` package directory (the root of the extension zip)."""
REPO_ROOT = PACKAGE_DIR.parent
"""The repository root: holds ``blender_manifest.toml``, ``models/``, ``assets/`` and ``.cache/``."""
CHARACTERS_DIR = REPO_ROOT / "assets" / "characters"
"""The bundled cast (a folder of the repository, not part of the installed package)."""


def bundled_model(name: str) -> Path | None:
    """A shipped file of ``models/`` (weights, the performer body templates): inside the package
    (the installed extension) or next to it (the repository); None when it is not there."""
    return next((p for p in (PACKAGE_DIR / "models" / name, REPO_ROOT / "models" / name) if p.is_file()), None)
