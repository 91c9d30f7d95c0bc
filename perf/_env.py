"""The environment of every speed script, set when it is imported (first, before bpy): a
throw-away Blender user folder and cache, so that a run never reads or writes the user's Blender
settings, and the repository and its ``tests/`` (the test rigs and helpers) on ``sys.path``.
``ROOT`` is the repository."""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp())
for _path in (ROOT / "tests", ROOT):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))
