"""The R²ET retargeting methods of both backends and the one cache of loaded weights.

:class:`R2ETMethod` runs the torch networks, :class:`NumpyR2ETMethod` their numpy twin; both
hand the same :class:`.inference.Networks` to :func:`.inference.retarget`, which does
everything around the networks. This module imports torch only when a torch method runs.
"""
from __future__ import annotations

import os

import numpy as np

from ..core.types import Character, Motion, RetargetResult
from . import inference
from .inference import DEFAULT_SMOOTHING_S, InferenceSettings
from .numpy_networks import NumpyR2ET

__all__ = ["R2ETMethod", "NumpyR2ETMethod", "load_weights", "make_method"]


class _Method(InferenceSettings):
    """What both methods share: the registry's names and the settings of :class:`InferenceSettings`
    (strength None: the model's default; meta None: the model's; chunk_frames None: the backend's
    :attr:`CHUNK_FRAMES`)."""

    name = "r2et"
    label = "R²ET"
    description = "Residual retargeting network (R²ET, CVPR 2023): skeleton- and shape-aware"
    CHUNK_FRAMES = 1024

    def __init__(self, model, strength: float | None = None, joint_weights=None, joint_modes=None,
                 source_shape=None, chunk_frames: int | None = None, meta: dict | None = None,
                 smoothing_s: float = DEFAULT_SMOOTHING_S, guard: bool = True,
                 contact_step: bool = True, checks: bool = True, contact_transfer: bool = False,
                 push_out: bool = True, fit_performer: bool = True, carry_claps: bool = True,
                 push_upper_arms: bool = True, semantic_refine: bool = True):
        self.model = model
        self.contact_transfer = bool(contact_transfer)
        """Whether the performer's self-contacts are carried to the target (:mod:`.contact_transfer`)
        instead of the nearest-surface contact step."""
        default_strength, default_meta = self._defaults(model)
        self._set_inference(default_strength if strength is None else strength, joint_weights, joint_modes,
                            source_shape, self.CHUNK_FRAMES if chunk_frames is None else chunk_frames, smoothing_s,
                            default_meta if meta is None else (meta or {}), guard, contact_step, checks, push_out,
                            fit_performer, carry_claps, push_upper_arms, semantic_refine)

    def _defaults(self, model) -> tuple[float, dict]:
        """(default strength, default meta) of ``model``."""
        return model.strength, model.meta


class R2ETMethod(_Method):
    """R²ET (the torch networks, :class:`.torch_model.R2ET`) behind the
    :class:`~..core.methods.RetargetMethod` interface.

    Inference runs in eval mode under ``torch.no_grad`` on all frames, in chunks of
    ``chunk_frames``; the result is deterministic. Root motion is Copy's (scaled by h_B / h_A).

    φ_B comes from the target's mesh (zeros without one). The source motion carries no mesh, so
    φ_A is ``source_shape`` when set (e.g. from the source character's mesh), else the training
    data's mean φ (``Normalization.phi_mean``); with a meshless target, φ_A = φ_B = 0. The shape
    module and the gate run in every case.

    ``info`` of the result holds the intermediates ``q_copy``, ``q_sem``, ``q_shape`` (T, 22, 4),
    ``w`` (T, 22) as numpy, plus the blend settings, for :func:`..core.blend.reblend`. The paper's ablations
    are blend settings: w/oGW = ``strength=0``; w/oW = ``joint_modes="fixed"`` (weights 1).
    """

    CHUNK_FRAMES = 2048

    def _defaults(self, model) -> tuple[float, dict]:
        return model.config.strength, {}

    @classmethod
    def from_file(cls, path, **kwargs) -> "R2ETMethod":
        from .model_io import load_model

        model, _config, meta = load_model(path)
        return cls(model, meta=meta, **kwargs)

    def _device(self):
        return next(self.model.parameters()).device

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        import torch

        model = self.model
        dev = self._device()

        class Networks:
            @staticmethod
            def skeleton(q, g_a, g_b):
                t = [torch.as_tensor(x, device=dev) for x in (q, g_a, g_b)]
                return model.skeleton_stage(*t)[0].cpu().double().numpy()

            @staticmethod
            def shape(q_sem, g_b, p_a, p_b, contact):
                t = [torch.as_tensor(x, device=dev) for x in (q_sem, g_b, p_a, p_b)]
                out = model.shape_stage(*t, contact=lambda q: contact(q.cpu().numpy()))
                return out[0].cpu().double().numpy(), out[1].cpu().double().numpy()

        was_training = model.training
        model.eval()
        try:
            with torch.no_grad():
                return inference.retarget(self, motion, character, Networks,
                                               model.normalization.phi_mean.detach().cpu().double().numpy(),
                                               contact_features=bool(model.config.contact_features))
        finally:
            model.train(was_training)


class NumpyR2ETMethod(_Method):
    """R²ET behind the :class:`~..core.methods.RetargetMethod` interface, torch-free
    (:class:`.numpy_networks.NumpyR2ET`).

    Same behaviour and ``info`` as :class:`R2ETMethod`: φ_B from the
    target's mesh (zeros without one); φ_A from ``motion.source``'s mesh, else ``source_shape``,
    else the training data's mean φ (zeros for both with a meshless target); root motion is Copy's
    (scaled by h_B / h_A); inputs are rounded to float32 like the torch method's.
    """

    backend = "numpy"

    @classmethod
    def from_file(cls, path, dtype=np.float32, **kwargs) -> "NumpyR2ETMethod":
        return cls(NumpyR2ET.load(path, dtype=dtype), **kwargs)

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        model = self.model

        class Networks:
            @staticmethod
            def skeleton(q, g_a, g_b):
                return model.skeleton_stage(q, g_a, g_b)[0]

            @staticmethod
            def shape(q_sem, g_b, p_a, p_b, contact):
                return model.shape_stage(q_sem, g_b, p_a, p_b, contact=contact)[:2]

        return inference.retarget(self, motion, character, Networks, self.model.phi_mean, backend="numpy",
                                       contact_features=bool(self.model.config.get("contact_features")))


_LOADED: dict[tuple, tuple] = {}
"""The last weights file loaded, by (path, mtime, backend, dtype): shared by every variant."""


def load_weights(path, backend: str, dtype=np.float32) -> tuple:
    """(model, meta) of a weights file for ``backend`` (``torch``: a .pt, ``numpy``: a .npz in
    ``dtype``), loaded once per file version and shared by the variants; a changed file (new
    mtime) is read again."""
    path = os.fspath(path)
    mtime = os.path.getmtime(path) if os.path.exists(path) else -1.0
    key = (os.path.abspath(path), mtime, backend, np.dtype(dtype).name)
    if key not in _LOADED:
        if backend == "torch":
            from .model_io import load_model

            model, _config, meta = load_model(path)
        else:
            model = NumpyR2ET.load(path, dtype=dtype)
            meta = model.meta
        _LOADED.clear()
        _LOADED[key] = (model, meta)
    return _LOADED[key]


def make_method(backend: str, path, name: str = "r2et", label: str = "R²ET", description: str | None = None,
                **kwargs):
    """An R²ET method on ``backend`` with the weights of ``path`` (through :func:`load_weights`),
    named as a variant of :data:`.variants.VARIANTS`; ``kwargs`` go to the method."""
    model, meta = load_weights(path, backend)
    cls = R2ETMethod if backend == "torch" else NumpyR2ETMethod
    m = cls(model, meta=meta, **kwargs)
    m.name, m.label = name, label
    if description is not None:
        m.description = description
    return m
