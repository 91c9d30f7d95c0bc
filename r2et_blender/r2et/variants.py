"""The one table of R²ET variants and the one check of a weights file, for every way of choosing
weights: the bundled ones, the command line's ``--weights``, the add-on preferences' Model File.

:func:`factories` turns a choice (backend, weights file) into one factory per variant;
:func:`..core.methods.set_backend` registers them (the registry asks for them when it is first
used). Nothing here imports torch or loads weights: a factory loads them when a method is made
(:func:`.methods.load_weights`, one cache for both backends).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Callable

from ..core.errors import R2ETError

__all__ = ["BUNDLED_WEIGHTS", "BUNDLED_NUMPY_WEIGHTS", "BACKENDS", "VARIANTS", "R2ET_VARIANTS", "WEIGHT_SUFFIXES",
           "check_weights_file", "bundled", "factories"]

BUNDLED_WEIGHTS = "r2et_cpu.pt"
"""File name of the shipped weights in ``models/`` (next to the package or inside the extension)."""
BUNDLED_NUMPY_WEIGHTS = "r2et_cpu.npz"
"""The same weights for the torch-free backend (:func:`.model_io.export_numpy`), next to the .pt."""
BACKENDS = ("auto", "torch", "numpy")
"""R²ET backends: ``auto`` = torch when it is installed and its weights ship, else numpy."""
VARIANTS: tuple[tuple[str, str, str, dict], ...] = (
    ("r2et", "R²ET", "residual retargeting network: skeleton + shape modules, learned gate", {}),
    ("r2et_wo_gw", "R²ET w/o shape & gate", "skeleton-aware module only (the paper's w/oGW)",
     {"strength": 0.0}),
    ("r2et_wo_w", "R²ET w/o gate", "shape module at full weight, no gate (the paper's w/oW)",
     {"joint_modes": "fixed", "joint_weights": 1.0}),
    ("r2et_no_guard", "R²ET w/o guard", "full R²ET without the contact guard (the networks' shape correction as is)",
     {"guard": False}),
    ("r2et_no_step", "R²ET w/o contact step",
     "full R²ET without the contact step (touching hands as the networks put them)", {"contact_step": False}),
    ("r2et_transfer", "R²ET with contact transfer",
     "full R²ET with the performer's self-contacts carried to the target's body (two-bone IK) instead of the "
     "nearest-surface contact step", {"contact_transfer": True}),
    ("r2et_no_push", "R²ET w/o push-out",
     "full R²ET with the shape module's arm correction (checked, scaled down to what it needs) instead of the "
     "push-out that takes the arms out of the body", {"push_out": False}),
    ("r2et_no_fit", "R²ET w/o fitted performer",
     "full R²ET that looks for no contacts of a performer without a body (a BVH motion) instead of fitting a "
     "body to its skeleton", {"fit_performer": False}),
    ("r2et_no_claps", "R²ET w/o clap hold",
     "full R²ET that lets the contact step and the push-out move each hand its own way where the performer's "
     "hands touch each other (claps and folded arms come apart more often)", {"carry_claps": False}),
    ("r2et_no_upper", "R²ET w/o upper-arm push",
     "full R²ET whose push-out takes only the hands and forearms out of the body, not the upper arms that sink "
     "into the side of a bulky body", {"push_upper_arms": False}),
    ("r2et_no_refine", "R²ET w/o semantic refinement",
     "full R²ET without the Gauss–Newton step that turns the skeleton-aware pose's arms nearer the performer's "
     "joint distances", {"semantic_refine": False}),
    ("r2et_no_checks", "R²ET w/o checks",
     "full R²ET without the do-no-harm checks (every residual of the networks on every frame)", {"checks": False}),
)
"""The one table of R²ET variants: (name, label, description, method keyword arguments). Every
choice of weights registers all of them, on either backend."""
R2ET_VARIANTS = tuple(v[0] for v in VARIANTS)
WEIGHT_SUFFIXES = {".pt": "torch", ".npz": "numpy"}
"""Weights file type → the backend that reads it."""


def _has_torch() -> bool:
    return importlib.util.find_spec("torch") is not None


def _check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise R2ETError(f"Unknown R²ET backend '{backend}'; use {', '.join(BACKENDS)}")


def check_weights_file(path, backend: str = "auto", *, where: str = "") -> None:
    """The one check of an R²ET weights file before it is registered: a .pt (torch) or .npz
    (numpy) file that exists and fits ``backend``. Raises R2ETError (one line; ``where`` is
    appended, e.g. "; fix it in the add-on preferences")."""
    p = Path(path)
    suffix = p.suffix.lower()
    _check_backend(backend)
    if suffix not in WEIGHT_SUFFIXES:
        raise R2ETError(f"'{p.name}' is no R²ET weights file (.pt for torch, .npz for numpy){where}")
    if not p.is_file():
        raise R2ETError(f"No R²ET weights file '{p}': it does not exist{where}")
    runs_on = WEIGHT_SUFFIXES[suffix]
    if backend not in ("auto", runs_on):
        other = next(s for s, b in WEIGHT_SUFFIXES.items() if b == backend)
        raise R2ETError(f"'{p.name}' runs on the {runs_on} backend; give the {other} file for the {backend} "
                        f"backend{where}")
    if runs_on == "torch" and not _has_torch():
        raise R2ETError(f"'{p.name}' needs PyTorch, which is not installed; give its .npz export for the "
                        f"numpy backend{where}")


def bundled(name: str) -> Path | None:
    """The shipped weights file ``name``: in ``models/`` inside the package (the extension) or
    next to it (the repository); None when it is not there."""
    from ..paths import bundled_model

    return bundled_model(name)


def _choose(backend: str, weights_file) -> tuple[str, Path] | None:
    """(backend, weights file) that R²ET runs with: ``weights_file`` when given (checked), else the
    bundled file of ``backend`` (``auto``: the .pt where torch is installed, else the .npz)."""
    has_torch = _has_torch()
    if weights_file is not None:
        return WEIGHT_SUFFIXES[Path(weights_file).suffix.lower()], Path(weights_file)
    pt = bundled(BUNDLED_WEIGHTS) if has_torch and backend != "numpy" else None
    if pt is not None:
        return "torch", pt
    npz = bundled(BUNDLED_NUMPY_WEIGHTS) if backend != "torch" else None
    return ("numpy", npz) if npz is not None else None


def factories(backend: str = "auto", weights_file=None, *, where: str = "",
              **method_kwargs) -> tuple[str | None, dict[str, Callable]]:
    """One factory per :data:`VARIANTS` entry for the weights chosen by ``backend`` and
    ``weights_file`` (checked by :func:`check_weights_file`; ``where`` goes into its message).
    ``method_kwargs`` go to every method; a variant's own settings (w/oGW's strength, w/oW's
    fixed weights) take precedence. Returns (the backend R²ET got, the factories); (None, {})
    when no weights fit."""
    _check_backend(backend)
    if backend == "torch" and not _has_torch():
        raise R2ETError("The torch backend needs PyTorch, which is not installed; choose numpy or auto")
    if weights_file is not None:
        check_weights_file(weights_file, backend, where=where)
    choice = _choose(backend, weights_file)
    if choice is None:
        return None, {}
    runs_on, path = choice

    def variant(name: str, label: str, description: str, kwargs: dict):
        def factory():
            from .methods import make_method

            return make_method(runs_on, path, name, label, description, **{**method_kwargs, **kwargs})
        return factory

    return runs_on, {name: variant(name, label, description, kwargs) for name, label, description, kwargs in VARIANTS}
