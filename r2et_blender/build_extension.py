"""Build the Blender extension zip with Blender's own extension tool (no ``bpy`` import).

Usage::

    python -m r2et_blender.build_extension --out DIR

The extension is staged into a temporary folder laid out as Blender expects (the zip root holds
``blender_manifest.toml`` and ``__init__.py``)::

    STAGE/
        blender_manifest.toml      <- the repository's top-level manifest
        __init__.py, core/, ...    <- the contents of r2et_blender/, less :data:`TOOL_PATHS`
        models/                    <- the repository's top-level models/ (when not empty)

and then ``blender_ext.py validate`` and ``blender_ext.py build`` from the ``bpy`` wheel
(``<site-packages>/bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py``) run on it with
the current Python. Tags are checked against the list Blender itself uses.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

MANIFEST_NAME = "blender_manifest.toml"

from .paths import PACKAGE_DIR, REPO_ROOT

_IGNORE = shutil.ignore_patterns(
    "__pycache__", "*.pyc", "*.pyo", ".*", "*.egg-info", "*.zip", "*.blend[1-9]"
)

TOOL_PATHS: tuple[str, ...] = (
    "training",                   # training the networks (needs torch)
    "dataset",                    # building the training/validation cache
    "evaluation",                 # the quality benchmark
    "library",                    # retargeting a motion library on dask (needs the cluster extra)
    "assets",                     # the character builder and its cards (needs anny)
    "demo.py",                    # the repository's demo (bundled characters live in the repository)
    "figures",                    # figure renderers of the demo, the README and the benchmark
    "build_extension.py",         # this builder
    "__main__.py",                # ``python -m r2et_blender`` (the add-on has the ``r2et`` command)
)
"""Paths inside r2et_blender/ that are tools of the repository, not of the add-on: left out of
the zip (the package installed with pip keeps them)."""

_TOOL_RELPATH = Path("scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
_TAGS_RELPATH = Path("scripts", "modules", "_bpy_internal", "extensions", "tags.py")


class ExtensionBuildError(RuntimeError):
    """Blender's extension tool rejected the package, or could not be found or run."""


def _bpy_package_dir() -> Path:
    """Directory of the installed ``bpy`` package, found without importing it."""
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError) as exc:  # pragma: no cover - broken installs
        raise ExtensionBuildError(f"cannot locate the bpy package: {exc}") from exc
    if spec is None:
        raise ExtensionBuildError(
            "the bpy package is not installed in this Python "
            f"({sys.executable}); install it with: pip install bpy==5.0.1"
        )
    if spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))).resolve()
    if spec.origin:
        return Path(spec.origin).resolve().parent
    raise ExtensionBuildError("cannot locate the bpy package directory")  # pragma: no cover


def _bpy_version_dirs() -> list[Path]:
    """``bpy/<major.minor>/`` folders that carry Blender's scripts, newest first."""
    bpy_dir = _bpy_package_dir()
    found = [p.parent.parent.parent.parent.parent for p in bpy_dir.glob(f"*/{_TOOL_RELPATH.as_posix()}")]

    def key(p: Path) -> tuple[int, ...]:
        try:
            return tuple(int(x) for x in p.name.split("."))
        except ValueError:
            return (-1,)

    return sorted(found, key=key, reverse=True)


def find_extension_tool() -> Path:
    """Path of Blender's ``blender_ext.py`` inside the installed ``bpy`` wheel."""
    override = os.environ.get("R2ET_BLENDER_EXT_TOOL")
    if override:
        path = Path(override)
        if not path.is_file():
            raise ExtensionBuildError(f"R2ET_BLENDER_EXT_TOOL={override!r} is not a file")
        return path
    dirs = _bpy_version_dirs()
    if not dirs:
        raise ExtensionBuildError(
            f"Blender's extension tool ({_TOOL_RELPATH.as_posix()}) was not found under "
            f"{_bpy_package_dir()}"
        )
    return dirs[0] / _TOOL_RELPATH


def find_valid_tags_file() -> Path | None:
    """The tag list Blender passes to the tool (``_bpy_internal/extensions/tags.py``), if present."""
    tool = find_extension_tool()
    # tool = <bpy>/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py
    version_dir = tool.parents[4]
    tags = version_dir / _TAGS_RELPATH
    return tags if tags.is_file() else None


def read_manifest(path: Path | None = None) -> dict:
    """Parse ``blender_manifest.toml`` (the repository's one by default)."""
    path = Path(path) if path is not None else REPO_ROOT / MANIFEST_NAME
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def run_extension_tool(args: list[str], *, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``blender_ext.py ARGS`` with the current Python; raise :class:`ExtensionBuildError`
    with the tool's output when it fails (non-zero exit or an error message)."""
    tool = find_extension_tool()
    cmd = [sys.executable, str(tool), *args]
    env = dict(os.environ)
    env.setdefault("PYTHONDONTWRITEBYTECODE", "1")
    proc = subprocess.run(
        cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, env=env, check=False
    )
    if check:
        output = (proc.stdout + proc.stderr).strip()
        failed = proc.returncode != 0 or any(
            line.lstrip().lower().startswith(("error", "fatal_error", "fatal error"))
            for line in output.splitlines()
        )
        if failed:
            raise ExtensionBuildError(
                f"Blender's extension tool failed (exit code {proc.returncode}):\n"
                f"  $ {' '.join(cmd)}\n{output}"
            )
    return proc


def _tags_args() -> list[str]:
    tags = find_valid_tags_file()
    return ["--valid-tags", str(tags)] if tags is not None else []


def validate(source: Path) -> str:
    """Validate an extension directory or zip with Blender's tool; return its output."""
    proc = run_extension_tool(["validate", str(source), *_tags_args()])
    return (proc.stdout + proc.stderr).strip()


def stage_extension(stage_dir: Path, *, manifest: Path | None = None, models: Path | None = None) -> Path:
    """Lay the extension out in ``stage_dir`` (created; must be empty or absent). Returns it."""
    stage_dir = Path(stage_dir)
    manifest = Path(manifest) if manifest is not None else REPO_ROOT / MANIFEST_NAME
    models = Path(models) if models is not None else REPO_ROOT / "models"
    if not manifest.is_file():
        raise ExtensionBuildError(f"manifest not found: {manifest}")
    if stage_dir.exists() and any(stage_dir.iterdir()):
        raise ExtensionBuildError(f"staging folder is not empty: {stage_dir}")

    shutil.copytree(PACKAGE_DIR, stage_dir, ignore=_IGNORE, dirs_exist_ok=True)
    for rel in TOOL_PATHS:
        path = stage_dir / rel
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    shutil.copy2(manifest, stage_dir / MANIFEST_NAME)

    if models.is_dir() and any(
        p.is_file() and not p.name.startswith(".") for p in models.rglob("*")
    ):
        target = stage_dir / "models"
        if target.exists():
            raise ExtensionBuildError(
                f"r2et_blender/ already contains a 'models' entry; cannot add {models}"
            )
        shutil.copytree(models, target, ignore=_IGNORE)
    return stage_dir


def build_extension(out_dir: Path) -> Path:
    """Stage, validate and build the extension; return the path of the zip in ``out_dir``."""
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = read_manifest()
    zip_path = out_dir / f"{meta['id']}-{meta['version']}.zip"
    with tempfile.TemporaryDirectory(prefix="r2et_ext_stage_") as tmp:
        stage = stage_extension(Path(tmp) / meta["id"])
        validate(stage)
        if zip_path.exists():
            zip_path.unlink()
        run_extension_tool(
            [
                "build",
                "--source-dir", str(stage),
                "--output-filepath", str(zip_path),
                *_tags_args(),
            ]
        )
    if not zip_path.is_file():
        raise ExtensionBuildError(f"the extension tool reported success but wrote no {zip_path}")
    return zip_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m r2et_blender.build_extension",
        description="Build the r2et_blender Blender extension zip with Blender's extension tool.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder for the zip")
    args = parser.parse_args(argv)
    try:
        zip_path = build_extension(args.out)
    except ExtensionBuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
