"""Retargeting methods behind one interface. Copy and Copy† live here; R²ET plugs in the same way.

A method maps a :class:`~.types.Motion` (played by character A) onto a
:class:`~.types.Character` B and returns a :class:`~.types.RetargetResult` (canonical frame,
metres, T-pose-relative rotations).
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from .errors import R2ETError
from .types import Character, Motion, RetargetResult


class RetargetMethod(Protocol):
    name: str
    label: str
    description: str

    def retarget(self, motion: Motion, character: Character) -> RetargetResult: ...


def scaled_root_trajectory(motion: Motion, character: Character, scale: float) -> np.ndarray:
    """Root trajectory of B: A's displacement from its reference hips position, times ``scale``,
    added to B's own reference hips position (so B's root keeps its own height and place).

    This is the integral of the reference's root velocity ``v_B = v_A · scale`` started at B's
    own root. Returns (T, 3), canonical frame, metres.
    """
    return character.offsets[0] + scale * (motion.root_positions - motion.offsets[0])


class Copy:
    """The paper's Copy baseline: copy canonical local rotations; root velocity × h_B / h_A.

    With ``scale_root=False`` it is Copy† (raw root velocity).
    """

    def __init__(self, scale_root: bool = True):
        self.scale_root = scale_root
        self.name = "copy" if scale_root else "copy_raw_root"
        self.label = "Copy" if scale_root else "Copy (raw root)"
        self.description = (
            "Copy joint rotations; root motion scaled by the height ratio"
            if scale_root else "Copy joint rotations and the unscaled root motion"
        )

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        scale = character.height / motion.height if self.scale_root else 1.0
        rotations = motion.rotations.copy()
        # Joints the target lacks have no bone to carry their rotation: fold nothing, the
        # parent carries on (the key writer only writes present joints).
        return RetargetResult(
            method=self.name,
            rotations=rotations,
            root_positions=scaled_root_trajectory(motion, character, scale),
            fps=motion.fps,
            extra_rotations={k: v.copy() for k, v in motion.extra_rotations.items()},
            info={"root_scale": scale},
        )


_REGISTRY: dict[str, Callable[[], RetargetMethod]] = {
    "copy": lambda: Copy(scale_root=True),
    "copy_raw_root": lambda: Copy(scale_root=False),
}


def register_method(name: str, factory: Callable[[], RetargetMethod]) -> None:
    """Make a method available by name (R²ET registers itself here)."""
    _REGISTRY[name] = factory


def available_methods() -> list[str]:
    return list(_REGISTRY)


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
    ("r2et_no_checks", "R²ET w/o checks",
     "full R²ET without the do-no-harm checks (every residual of the networks on every frame)", {"checks": False}),
)
"""The one table of R²ET variants: (name, label, description, method keyword arguments). Every
way of choosing weights (bundled, ``--weights``, the add-on preferences' Model File) registers
all of them, on either backend (:func:`set_backend`; the numpy backend's table
``numpy_model.VARIANTS`` must equal this one, a test checks it)."""
R2ET_VARIANTS = tuple(v[0] for v in VARIANTS)
WEIGHT_SUFFIXES = {".pt": "torch", ".npz": "numpy"}
"""Weights file type → the backend that reads it."""


def check_weights_file(path, backend: str = "auto", *, where: str = "") -> None:
    """The one check of an R²ET weights file before it is registered, for the command line's
    ``--weights`` and the add-on preferences' Model File: a .pt (torch) or .npz (numpy) file
    that exists and fits ``backend``. Raises R2ETError (one line; ``where`` is appended, e.g.
    "; fix it in the add-on preferences")."""
    import importlib.util
    from pathlib import Path

    p = Path(path)
    suffix = p.suffix.lower()
    if backend not in BACKENDS:
        raise R2ETError(f"Unknown R²ET backend '{backend}'; use {', '.join(BACKENDS)}")
    if suffix not in WEIGHT_SUFFIXES:
        raise R2ETError(f"'{p.name}' is no R²ET weights file (.pt for torch, .npz for numpy){where}")
    if not p.is_file():
        raise R2ETError(f"No R²ET weights file '{p}': it does not exist{where}")
    runs_on = WEIGHT_SUFFIXES[suffix]
    if backend not in ("auto", runs_on):
        other = next(s for s, b in WEIGHT_SUFFIXES.items() if b == backend)
        raise R2ETError(f"'{p.name}' runs on the {runs_on} backend; give the {other} file for the {backend} "
                        f"backend{where}")
    if runs_on == "torch" and importlib.util.find_spec("torch") is None:
        raise R2ETError(f"'{p.name}' needs PyTorch, which is not installed; give its .npz export for the "
                        f"numpy backend{where}")


def _bundled(name: str):
    from pathlib import Path

    here = Path(__file__).resolve().parent.parent
    return next((p for p in (here / "models" / name, here.parent / "models" / name) if p.is_file()), None)


def _register_torch_methods(backend: str = "auto", weights_file=None) -> str | None:
    """R²ET (with the bundled weights, if any, or ``weights_file``: a .pt, or a .npz for the
    numpy backend) on ``backend`` (see :data:`BACKENDS`), and the ``optim`` baseline where torch
    is installed. Nothing heavy is imported until a method is used. Returns the backend R²ET got
    ("torch" or "numpy"), None when no weights fit."""
    import importlib.util
    from pathlib import Path

    if backend not in BACKENDS:
        raise R2ETError(f"Unknown R²ET backend '{backend}'; use {', '.join(BACKENDS)}")
    has_torch = importlib.util.find_spec("torch") is not None
    if backend == "torch" and not has_torch:
        raise R2ETError("The torch backend needs PyTorch, which is not installed; choose numpy or auto")
    for name in (*R2ET_VARIANTS, "optim"):
        _REGISTRY.pop(name, None)
    if has_torch and importlib.util.find_spec(f"{__package__.rpartition('.')[0]}.training") is not None:
        def optim():  # (the extension zip has no training package)
            from ..training.optim import OptimRetarget

            return OptimRetarget()

        _REGISTRY["optim"] = optim
    chosen = Path(weights_file) if weights_file is not None else None
    if chosen is not None:
        check_weights_file(chosen, backend)
    if chosen is not None and chosen.suffix.lower() == ".npz":
        weights, npz_choice = None, chosen
    elif chosen is not None:
        weights, npz_choice = chosen, None
    else:
        weights = _bundled(BUNDLED_WEIGHTS) if has_torch and backend != "numpy" else None
        npz_choice = _bundled(BUNDLED_NUMPY_WEIGHTS) if backend != "torch" else None
    if weights is None:
        npz = npz_choice
        if npz is None:
            return None
        from .numpy_model import register_numpy_methods

        register_numpy_methods(npz)
        return "numpy"

    def variant(name: str, label: str, description: str, **kwargs):
        def factory():
            from .model import R2ETMethod, load_bundled

            model, meta = load_bundled(weights)
            m = R2ETMethod(model, meta=meta, **kwargs)
            m.name, m.label, m.description = name, label, description
            return m
        return factory

    for name, label, description, kwargs in VARIANTS:
        _REGISTRY[name] = variant(name, label, description, **kwargs)
    return "torch"


def set_backend(backend: str, weights_file=None) -> str | None:
    """Re-register R²ET on ``backend`` (the add-on preference: auto / torch / numpy), with the
    bundled weights or ``weights_file``. Returns the backend in use (None: no weights for it).
    Raises R2ETError (one line) for torch without PyTorch or a missing file."""
    return _register_torch_methods(backend, weights_file)


_register_torch_methods()

PREFERRED = ("r2et", "copy")
"""What ``auto`` picks: R²ET once its weights are installed (it registers itself), else Copy."""


def resolve_method(name: str) -> tuple[str, str]:
    """Resolve ``auto`` to the best available method. Returns (method name, note for the user)."""
    if name != "auto":
        get_method(name)
        return name, ""
    for candidate in PREFERRED:
        if candidate in _REGISTRY:
            note = "" if candidate == PREFERRED[0] else "no R²ET weights yet: using Copy"
            return candidate, note
    raise R2ETError("no retargeting method available")


def get_method(name: str) -> RetargetMethod:
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise R2ETError(f"Unknown method '{name}'; available: {', '.join(_REGISTRY)}") from None
    return factory()
