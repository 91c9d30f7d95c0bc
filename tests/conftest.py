"""Shared pytest setup and fixtures.

Keep this module light: it must not import ``bpy`` (or torch) at import time, so that runs of the
bpy-free core tests stay fast. Import heavy modules inside fixtures.
"""
from __future__ import annotations

# --- Hermetic environment: must run before anything imports bpy. ----------------------------
import atexit
import os
import shutil
import tempfile

_HERMETIC_VARS = ("BLENDER_USER_RESOURCES", "XDG_CACHE_HOME")
if not all(os.environ.get(name) for name in _HERMETIC_VARS):
    _hermetic_root = tempfile.mkdtemp(prefix="r2et_tests_")
    atexit.register(shutil.rmtree, _hermetic_root, ignore_errors=True)
    for _name in _HERMETIC_VARS:
        if not os.environ.get(_name):
            _path = os.path.join(_hermetic_root, _name.lower())
            os.makedirs(_path, exist_ok=True)
            os.environ[_name] = _path
# Under pytest-xdist (scripts/test.sh runs the full suite on two workers) each worker process
# gets its own Blender user folder and cache below them, so that two installs of the extension
# or two cache writes never meet.
_worker = os.environ.get("PYTEST_XDIST_WORKER")
if _worker:
    for _name in _HERMETIC_VARS:
        _path = os.path.join(os.environ[_name], _worker)
        os.makedirs(_path, exist_ok=True)
        os.environ[_name] = _path
os.environ["OMP_NUM_THREADS"] = "1"  # steady torch timings on few cores
# ----------------------------------------------------------------------------------------------

from pathlib import Path

import pytest

from r2et_blender.paths import REPO_ROOT


@pytest.fixture
def empty_scene():
    """Reset Blender to an empty scene before the test; yields the active scene."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context.scene


@pytest.fixture(scope="session")
def broad_character():
    """A synthetic character with a broad torso (training.synthetic), for the contact tests."""
    from r2et_blender.training import synthetic

    return synthetic.synthetic_character("broad", width=1.4, limb_radius=0.05, resolution=8)


@pytest.fixture(scope="session")
def broad_geo(broad_character):
    """The contact geometry (core.contact_features) of :func:`broad_character`."""
    from r2et_blender.core import contact_features

    c = broad_character
    return contact_features.geometry(c.offsets, c.vertices, c.weights)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared material folder (``$R2ET_SHARED``, else ``<repo>/../shared``); skips if absent."""
    env = os.environ.get("R2ET_SHARED")
    path = Path(env) if env else REPO_ROOT.parent / "shared"
    if not path.is_dir():
        source = "R2ET_SHARED" if env else "default location <repo>/../shared"
        pytest.skip(f"shared material not found at {path} ({source}); set R2ET_SHARED to its folder")
    return path


@pytest.fixture(scope="session")
def built_extension_zip(tmp_path_factory) -> Path:
    """The Blender extension zip, built once per session with Blender's own extension tool."""
    from r2et_blender.build_extension import build_extension

    return build_extension(tmp_path_factory.mktemp("extension"))


BANDAI_ARCHIVES = {"dataset-1": "dataset-1-subset.tar.xz", "dataset-2": "dataset-2.tar.xz"}


@pytest.fixture(scope="session")
def bandai_clip(shared_dir, tmp_path_factory):
    """Extract Bandai Namco BVH clips from ../shared into a temporary cache (never the repo).

    Returns a function ``clip(name, archive="dataset-1") -> Path``.
    """
    import tarfile

    cache = tmp_path_factory.mktemp("bandai")
    archive_dir = shared_dir / "data" / "motions" / "bandai-namco"

    def clip(name: str, archive: str = "dataset-1") -> Path:
        out = cache / name
        if not out.exists():
            with tarfile.open(archive_dir / BANDAI_ARCHIVES[archive], "r:xz") as tar:
                member = next((m for m in tar if m.name.rsplit("/", 1)[-1] == name), None)
                if member is None:
                    pytest.fail(f"{name} is not in {BANDAI_ARCHIVES[archive]}")
                out.write_bytes(tar.extractfile(member).read())
        return out

    return clip


EXTENSION_MODULE = "bl_ext.user_default.r2et_blender"
"""Module name of the installed extension (repository ``user_default``, id ``r2et_blender``)."""


@pytest.fixture(scope="session")
def installed_extension(built_extension_zip):
    """The built extension zip installed into ``user_default`` and enabled, once per session
    (a Blender class can be registered only once per process, so the dev package is never
    registered in tests). Yields the installed package module (``bl_ext.user_default.r2et_blender``).
    Tests that disable the add-on must enable it again before they end."""
    import importlib
    import sys

    import bpy

    result = bpy.ops.extensions.package_install_files(
        filepath=str(built_extension_zip), repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}, result
    assert EXTENSION_MODULE in bpy.context.preferences.addons, "the extension was not enabled"
    module = sys.modules.get(EXTENSION_MODULE) or importlib.import_module(EXTENSION_MODULE)
    yield module
    # Uninstall (disables it too), so that a non-hermetic BLENDER_USER_RESOURCES is left clean.
    repos = [r.module for r in bpy.context.preferences.extensions.repos]
    bpy.ops.extensions.package_uninstall(repo_index=repos.index("user_default"), pkg_id="r2et_blender")


def export_test_character(path: Path, **build_kwargs) -> Path:
    """Build a test character (tests/rigs.py) in an empty scene and export it as .glb."""
    import bpy

    import rigs

    bpy.ops.wm.read_homefile(use_empty=True)
    arm, mesh = rigs.build_character(**build_kwargs)
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob in (arm, mesh))
    bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True, export_format="GLB")
    return path


@pytest.fixture(scope="session")
def random_r2et_npz(tmp_path_factory) -> Path:
    """A randomly initialised cpu-preset R²ET, moved off its identity initialisation (so the shape
    module and the gate change the pose), exported for the numpy backend (no trained weights are
    needed for tests of the add-on's plumbing)."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from r2et_blender.r2et.config import preset_config
    from r2et_blender.r2et.torch_model import R2ET
    from r2et_blender.r2et.model_io import export_numpy

    torch.manual_seed(0)
    model = R2ET(preset_config("cpu"))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    return export_numpy(tmp_path_factory.mktemp("random_r2et") / "r2et_random.npz", model.eval())
