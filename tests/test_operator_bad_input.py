"""Bad input through the installed ``r2et.retarget`` operator (issue #17): non-finite keys, an
empty action, a target without a body, and a custom model file that every R²ET variant uses.

Refusals are checked with :func:`test_operator_errors._expect_error`: one line through
``self.report``, ``{'CANCELLED'}``, the same line from the modal run, and the scene unchanged.
"""
from __future__ import annotations

import importlib

import pytest

import rigs
from test_operator_errors import _choose, _expect_error, _source, _target, op_class, scene  # noqa: F401


def _ext(ext, name):
    return importlib.import_module(f"{ext.__name__}.{name}")


def test_nan_key_names_bone_and_frame(scene, op_class):
    src = _source()
    action = src.animation_data.action
    bag = action.layers[0].strips[0].channelbag(action.slots[0])
    curve = next(fc for fc in bag.fcurves if fc.array_index == 1)
    curve.keyframe_points[1].co.y = float("nan")  # the hips' rotation at frame 9
    tgt, _ = _target()
    _choose(src, tgt)
    message = _expect_error(op_class, contains=("Src", "not finite", "at frame"))
    assert "Hips" in message


def test_empty_action_is_refused(scene, op_class):
    import bpy

    src, _ = rigs.build_character("mixamo", "T", name="Empty", with_mesh=False, location=(-1.5, 0, 0))
    src.animation_data_create().action = bpy.data.actions.new("Nothing")
    tgt, _ = _target()
    _choose(src, tgt)
    _expect_error(op_class, contains=("Nothing", "no keyframes"))


@pytest.fixture
def custom_model(installed_extension, random_r2et_npz, tmp_path):
    """A random R²ET saved as a .pt and chosen as the preferences' Model File."""
    import bpy
    import torch

    from r2et_blender.r2et.config import preset_config
    from r2et_blender.r2et.torch_model import R2ET
    from r2et_blender.r2et.model_io import save_model

    torch.manual_seed(3)
    model = R2ET(preset_config("cpu"))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape) * 0.05)
    path = save_model(tmp_path / "custom.pt", model.eval()) or tmp_path / "custom.pt"
    prefs = bpy.context.preferences.addons[installed_extension.__name__].preferences
    prefs.backend = "torch"
    prefs.model_file = str(path)
    assert prefs.status == "", prefs.status
    yield model
    prefs.model_file = ""
    prefs.backend = "auto"


def test_custom_pt_reaches_every_variant(installed_extension, custom_model):
    """Every R²ET variant (the one table, ``r2et.variants.VARIANTS``) runs the preferences' .pt."""
    import bpy
    import torch

    methods = _ext(installed_extension, "core.methods")
    variants = _ext(installed_extension, "r2et.variants")
    _ext(installed_extension, "blender.preferences").apply(bpy.context)
    want = {k: v for k, v in custom_model.state_dict().items()}
    assert len(variants.R2ET_VARIANTS) >= 5
    for name in variants.R2ET_VARIANTS:
        got = methods.get_method(name).model.state_dict()
        assert all(torch.equal(got[k], v) for k, v in want.items()), f"{name} does not use the Model File"


def test_custom_npz_reaches_every_variant(installed_extension, random_r2et_npz):
    """A .npz Model File on the numpy backend reaches every R²ET variant too (one table, one
    registration for every way of choosing weights)."""
    import bpy
    import numpy as np

    methods = _ext(installed_extension, "core.methods")
    variants = _ext(installed_extension, "r2et.variants")
    prefs = bpy.context.preferences.addons[installed_extension.__name__].preferences
    prefs.backend = "numpy"
    prefs.model_file = str(random_r2et_npz)
    try:
        assert prefs.status == "", prefs.status
        _ext(installed_extension, "blender.preferences").apply(bpy.context)
        with np.load(random_r2et_npz, allow_pickle=False) as data:
            want = {k: data[k] for k in data.files if not k.startswith(("__", "normalization."))}
        for name in variants.R2ET_VARIANTS:
            got = methods.get_method(name).model.arrays
            assert set(got) == set(want) and all(np.array_equal(got[k], v) for k, v in want.items()), \
                f"{name} does not use the Model File"
    finally:
        prefs.model_file = ""
        prefs.backend = "auto"


def test_target_without_body_is_said(scene, installed_extension, random_r2et_npz):
    """R²ET onto an armature whose mesh is not bound to it: the run says so."""
    import bpy

    prefs = bpy.context.preferences.addons[installed_extension.__name__].preferences
    prefs.model_file = str(random_r2et_npz)
    try:
        src = _source()
        tgt, mesh = _target()
        mesh.modifiers.clear()  # vertex groups kept, no Armature modifier
        mesh.parent = None
        _choose(src, tgt, method="r2et")
        assert bpy.ops.r2et.retarget() == {"FINISHED"}
        report = bpy.context.scene.r2et.last_report
        assert "no body" in report and mesh.name in report and "not bound" in report, report
    finally:
        prefs.model_file = ""
