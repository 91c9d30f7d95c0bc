"""Optional modules: a missing one is one clear line naming the pip extra that installs it.

The add-on runs on what Blender ships (numpy, mathutils, bmesh, bpy); scipy, trimesh, libigl,
tqdm, torch and dask are accelerators or tools' dependencies (training, the benchmark, dataset
building, the library command). Code that needs one imports it through :func:`require`, so that
a stock Blender (or any environment without the extra) gets :class:`MissingExtra` — an
``ImportError`` and an :class:`~.errors.R2ETError`, whose message is shown as it is — instead of
a traceback.
"""
from __future__ import annotations

import importlib

from .errors import R2ETError

__all__ = ["EXTRAS", "MissingExtra", "install_hint", "missing_extra", "require"]

EXTRAS = {"torch": "torch", "scipy": "test", "trimesh": "test", "igl": "test", "matplotlib": "plot",
          "anny": "assets", "pytest": "test", "hypothesis": "test", "dask": "cluster", "distributed": "cluster"}
"""The pip extra of pyproject.toml that installs each optional module (tqdm is a plain dependency)."""


def install_hint(module: str) -> str:
    """How to install the top-level ``module``: ``pip install "r2et-blender[EXTRA]"`` (or the
    module itself when no extra holds it)."""
    top = module.split(".")[0]
    extra = EXTRAS.get(top)
    return f'pip install "r2et-blender[{extra}]"' if extra else f"pip install {top}"


class MissingExtra(R2ETError, ImportError):
    """An optional module is not installed (one line: what needs it and how to install it)."""


def missing_extra(module: str, extra: str, purpose: str) -> MissingExtra:
    """The error for ``module`` missing, needed by ``purpose``, installed by the pip ``extra``."""
    return MissingExtra(f"{purpose} needs {module}, which is not installed; "
                        f"install it with: pip install \"r2et-blender[{extra}]\"")  # one line


def require(module: str, extra: str, purpose: str):
    """Import and return ``module``; raise :func:`missing_extra` (without a chained traceback)
    when it cannot be imported."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise missing_extra(module, extra, purpose) from None
