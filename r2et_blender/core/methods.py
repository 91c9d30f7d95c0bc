"""Retargeting methods behind one interface, and their registry. Copy and Copy† live here; the
R²ET variants (:mod:`..r2et.variants`) are registered when the registry is first used.

A method maps a :class:`~.types.Motion` (played by character A) onto a
:class:`~.types.Character` B and returns a :class:`~.types.RetargetResult` (canonical frame,
metres, T-pose-relative rotations).
"""
from __future__ import annotations

from typing import Callable, Protocol


from .errors import R2ETError
from .root_motion import scaled_root_trajectory
from .types import Character, Motion, RetargetResult


class RetargetMethod(Protocol):
    name: str
    label: str
    description: str

    def retarget(self, motion: Motion, character: Character) -> RetargetResult: ...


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
_R2ET_REGISTERED: list[str] = []
"""The R²ET variants :func:`set_backend` registered last."""
_ASKED = False
"""Whether R²ET has been registered (on first use of the registry, or by :func:`set_backend`)."""


def _ensure_r2et() -> None:
    """Register R²ET with the bundled weights the first time the registry is used."""
    if not _ASKED:
        set_backend("auto")


def register_method(name: str, factory: Callable[[], RetargetMethod]) -> None:
    """Make a method available by name (a tool's own baseline, e.g. the benchmark's ``optim``)."""
    _ensure_r2et()
    _REGISTRY[name] = factory


def available_methods() -> list[str]:
    _ensure_r2et()
    return list(_REGISTRY)


def set_backend(backend: str, weights_file=None, *, where: str = "", **method_kwargs) -> str | None:
    """(Re-)register every R²ET variant (:data:`..r2et.variants.VARIANTS`) on ``backend`` (auto /
    torch / numpy), with the bundled weights or ``weights_file`` (a .pt, or a .npz for the numpy
    backend), after the one weights check (:func:`..r2et.variants.check_weights_file`; ``where``
    goes into its message). ``method_kwargs`` go to every variant. Nothing heavy is imported
    until a method is made. Returns the backend in use (None: no weights for it). Raises
    R2ETError (one line) for torch without PyTorch or a bad file."""
    global _ASKED
    from ..r2et import variants

    _ASKED = True
    got, factories = variants.factories(backend, weights_file, where=where, **method_kwargs)
    for name in _R2ET_REGISTERED:
        _REGISTRY.pop(name, None)
    _R2ET_REGISTERED[:] = list(factories)
    _REGISTRY.update(factories)
    return got


PREFERRED = ("r2et", "copy")
"""What ``auto`` picks: R²ET once its weights are installed, else Copy."""


def resolve_method(name: str) -> tuple[str, str]:
    """Resolve ``auto`` to the best available method. Returns (method name, note for the user)."""
    _ensure_r2et()
    if name != "auto":
        get_method(name)
        return name, ""
    for candidate in PREFERRED:
        if candidate in _REGISTRY:
            note = "" if candidate == PREFERRED[0] else "no R²ET weights yet: using Copy"
            return candidate, note
    raise R2ETError("no retargeting method available")


def get_method(name: str) -> RetargetMethod:
    _ensure_r2et()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise R2ETError(f"Unknown method '{name}'; available: {', '.join(_REGISTRY)}") from None
    return factory()
