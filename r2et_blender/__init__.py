"""r2et-blender: skinned motion retargeting (R²ET) for Blender.

This package is at once an importable Python package (``pip install -e .``; the bpy-free core
lives in :mod:`r2et_blender.core`) and the code of the Blender extension (``register`` /
``unregister`` below). Importing it does not import ``bpy``.
"""
from __future__ import annotations

__version__ = "0.1.0"


def register() -> None:
    """Blender entry point: register operators, panel, properties and the ``r2et`` CLI command."""
    from .blender import registration

    registration.register()


def unregister() -> None:
    from .blender import registration

    registration.unregister()
