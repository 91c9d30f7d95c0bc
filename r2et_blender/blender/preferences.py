"""Add-on preferences (Edit > Preferences > Add-ons > R²ET): backend, threads, model file.

- **Backend** (auto / torch / numpy): where R²ET runs (:func:`..core.methods.set_backend`).
- **Threads**: PyTorch's intra-op threads (``torch.set_num_threads``), applied only once torch has
  been imported by someone (it is never imported just for this); the numpy backend ignores it.
- **Model file**: empty = the bundled weights. When set, every R²ET variant (``r2et``,
  ``r2et_wo_w``, ``r2et_no_guard``, ...) uses this file instead: a ``.pt`` checkpoint on the torch
  backend (needs PyTorch), a ``.npz`` export on the numpy backend.

Update callbacks never raise: a problem is kept in :attr:`R2ETPreferences.status` (shown in the
preferences, printed to the console), and reported again by ``r2et.retarget`` when it runs.
"""
from __future__ import annotations

import os
import sys

import bpy

from ..core.errors import R2ETError

ADDON_ID = __package__.rpartition(".")[0]
"""Module name of the add-on (``bl_ext.user_default.r2et_blender`` once installed): the package
above this ``blender`` sub-package."""

_applied: tuple | None = ("auto", "")
"""(backend, model file, file mtime) last applied; the registry starts with ``auto``."""


def get(context=None):
    """The add-on's preferences, or None when the add-on is not enabled (e.g. the dev package)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    return addon.preferences if addon is not None else None


def _model_key(path: str) -> tuple:
    try:
        return (path, os.path.getmtime(path))
    except OSError:
        return (path, None)


def _register_model_file(path: str, backend: str) -> None:
    """Make every R²ET variant (``r2et.variants.VARIANTS``: ``r2et``, ``r2et_wo_w``,
    ``r2et_no_guard``, ...) use the weights of ``path``, after the one weights check;
    raises R2ETError (one line)."""
    from ..core import methods

    methods.set_backend(backend, weights_file=path, where="; fix it in the add-on preferences")


def _apply_threads(threads: int) -> None:
    torch = sys.modules.get("torch")  # never import torch only for this
    if torch is not None and hasattr(torch, "set_num_threads"):
        if torch.get_num_threads() != threads:
            torch.set_num_threads(int(threads))


def apply(context=None, *, force: bool = False) -> None:
    """Bring the core in line with the preferences (backend, model file, threads). Cheap when
    nothing changed. Raises R2ETError (one line) when they cannot be applied."""
    global _applied
    from ..core import methods

    prefs = get(context)
    if prefs is None:
        return
    _apply_threads(prefs.threads)
    path = bpy.path.abspath(prefs.model_file) if prefs.model_file else ""
    key = (prefs.backend, *(_model_key(path) if path else ("",)))
    if not force and key == _applied:
        return
    _applied = None  # half-applied until both steps succeed
    methods.set_backend(prefs.backend)
    if path:
        _register_model_file(path, prefs.backend)
    _applied = key


def _on_update(self, context) -> None:
    try:
        apply(context, force=True)
    except R2ETError as exc:
        self.status = str(exc)
        print(f"R²ET preferences: {exc}")
    except Exception as exc:  # never raise from an update callback
        self.status = f"Cannot apply the R²ET preferences: {type(exc).__name__}: {exc}"
        print(self.status)
    else:
        self.status = ""


def _on_threads(self, _context) -> None:
    try:
        _apply_threads(self.threads)
    except Exception as exc:  # never raise from an update callback
        self.status = f"Cannot set the PyTorch threads: {exc}"
        print(self.status)


class R2ETPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    backend: bpy.props.EnumProperty(
        name="Backend",
        items=[("auto", "Auto", "PyTorch when it is installed (and its weights ship), else numpy"),
               ("torch", "PyTorch", "Run R²ET with PyTorch (must be installed in Blender's Python)"),
               ("numpy", "numpy", "Run R²ET with numpy only (works in a stock Blender)")],
        default="auto", update=_on_update, description="Where the R²ET network runs")
    threads: bpy.props.IntProperty(
        name="Threads", min=1, max=16, default=1, update=_on_threads,
        description="PyTorch threads for the torch backend (applied once PyTorch is loaded)")
    model_file: bpy.props.StringProperty(
        name="Model File", subtype="FILE_PATH", default="", update=_on_update,
        description="R²ET weights used by every R²ET method instead of the bundled ones: a .pt checkpoint "
                    "(torch backend) or a .npz export (numpy backend); empty = bundled weights")
    status: bpy.props.StringProperty(name="Status", default="", options={"SKIP_SAVE"},
                                     description="Last problem applying these preferences")

    def draw(self, _context):
        layout = self.layout
        layout.prop(self, "backend")
        layout.prop(self, "threads")
        layout.prop(self, "model_file")
        if self.status:
            layout.label(text=self.status, icon="ERROR")


CLASSES = [R2ETPreferences]
