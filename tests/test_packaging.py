"""Packaging: pip metadata, the Blender extension manifest and zip, and bpy-free imports."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest

import r2et_blender
from r2et_blender import build_extension as bx
from r2et_blender.paths import REPO_ROOT

PACKAGE_DIR = REPO_ROOT / "r2et_blender"


def _zip_names(zip_path: Path) -> set[str]:
    with zipfile.ZipFile(zip_path) as zf:
        return set(zf.namelist())


def _source_files(pattern: str) -> list[str]:
    """Package files matching ``pattern`` as zip member names (relative, posix)."""
    return sorted(
        p.relative_to(PACKAGE_DIR).as_posix()
        for p in PACKAGE_DIR.glob(pattern)
        if p.is_file() and "__pycache__" not in p.parts
    )


# --- (a) Blender's validator ----------------------------------------------------------------------


def test_extension_tool_is_found_without_importing_bpy():
    tool = bx.find_extension_tool()
    assert tool.is_file() and tool.name == "blender_ext.py"
    assert bx.find_valid_tags_file() is not None, "Blender's tags.py list should ship with bpy"


def test_validator_accepts_staged_manifest(tmp_path):
    stage = bx.stage_extension(tmp_path / "stage")
    assert (stage / "blender_manifest.toml").is_file()
    assert (stage / "__init__.py").is_file()
    output = bx.validate(stage)
    assert "success" in output.lower(), output


def test_validator_accepts_built_zip(built_extension_zip):
    output = bx.validate(built_extension_zip)
    assert "success" in output.lower(), output


def _break_tagline(text: str) -> str:
    tagline = tomllib.loads(text)["tagline"]
    return text.replace(f'tagline = "{tagline}"', 'tagline = "Ends with a full stop."')


def _break_tags(text: str) -> str:
    return text.replace('tags = ["Animation"]', 'tags = ["NotARealTag"]')


@pytest.mark.parametrize("breaker", [_break_tagline, _break_tags], ids=["tagline-punctuation", "unknown-tag"])
def test_validator_failures_are_reported(tmp_path, breaker):
    """The build helper must fail loudly when Blender's tool rejects the manifest."""
    text = (REPO_ROOT / "blender_manifest.toml").read_text(encoding="utf-8")
    broken = breaker(text)
    assert broken != text
    bad_manifest = tmp_path / "blender_manifest.toml"
    bad_manifest.write_text(broken, encoding="utf-8")
    stage = bx.stage_extension(tmp_path / "stage", manifest=bad_manifest)
    with pytest.raises(bx.ExtensionBuildError):
        bx.validate(stage)


# --- (b) zip layout ---------------------------------------------------------------------------


def test_zip_root_layout(built_extension_zip):
    names = _zip_names(built_extension_zip)
    for required in ("blender_manifest.toml", "__init__.py", "core/__init__.py", "core/skeleton.py"):
        assert required in names, f"{required} missing from the zip root: {sorted(names)}"
    # Everything is at the root (no wrapping folder), and no caches or tests are shipped.
    assert not any(n.startswith("r2et_blender/") for n in names), sorted(names)
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names), sorted(names)
    assert not any(n.startswith("tests/") for n in names), sorted(names)
    # Every Python and JSON file of the add-on is shipped (the repository's tools are not).
    missing = [n for n in _source_files("**/*.py") + _source_files("**/*.json")
               if n not in names and not _is_tool(n)]
    assert not missing, f"package files missing from the zip: {missing}"


def _is_tool(name: str) -> bool:
    return any(name == t or name.startswith(t + "/") for t in bx.TOOL_PATHS)


ZIP_BUDGET_BYTES = 5 * 1024 * 1024
"""The zip holds the add-on's code (~0.4 MB), the bundled weights and the performer body templates
(models/, ~4 MB)."""


def test_zip_is_the_add_on(built_extension_zip):
    """Exactly the add-on: the package's code less the repository's tools (training, dataset
    building, the benchmark, the character builder, the demo and its figure renderers, the zip
    builder), the manifest and the bundled models; within the size budget."""
    names = _zip_names(built_extension_zip)
    files = {n for n in names if not n.endswith("/")}
    code = {n for n in _source_files("**/*") if not _is_tool(n)}
    models = {p.relative_to(REPO_ROOT).as_posix() for p in (REPO_ROOT / "models").rglob("*")
              if p.is_file() and not p.name.startswith(".")}
    assert files == code | models | {"blender_manifest.toml"}, sorted(files ^ (code | models | {"blender_manifest.toml"}))
    for tool in ("training/trainer.py", "dataset/build.py", "evaluation/runner.py", "assets/build_characters.py",
                 "demo.py", "figures/grids.py", "figures/contact_sheet.py", "build_extension.py",
                 "library/cli.py"):
        assert (PACKAGE_DIR / tool).is_file(), f"{tool} moved: update build_extension.TOOL_PATHS"
        assert tool not in files
    assert built_extension_zip.stat().st_size <= ZIP_BUDGET_BYTES, built_extension_zip.stat().st_size
    code_bytes = sum(zipfile.ZipFile(built_extension_zip).getinfo(n).file_size for n in code)
    assert code_bytes < 1024 * 1024, code_bytes  # uncompressed code well under a megabyte


def test_add_on_modules_never_import_the_tools():
    """No module that ships in the zip imports a tool package at import time or in a function."""
    import re

    pattern = re.compile(r"^\s*(from|import)\s+[.\w]*\b(training|dataset|evaluation|library|assets|demo|figures|contact_sheet)\b",
                         re.MULTILINE)
    offenders = []
    for rel in _source_files("**/*.py"):
        if _is_tool(rel):
            continue
        text = (PACKAGE_DIR / rel).read_text(encoding="utf-8")
        for m in pattern.finditer(text):
            line = text[m.start():text.find("\n", m.start())].strip()
            if rel == "cli.py":  # the subprograms, imported by name with a one-line error
                continue
            offenders.append(f"{rel}: {line}")
    assert not offenders, offenders


def test_zip_contains_presets(built_extension_zip):
    presets = _source_files("core/presets/*.json")
    if not presets:
        pytest.skip("r2et_blender/core/presets/ holds no *.json yet")
    names = _zip_names(built_extension_zip)
    assert all(p in names for p in presets), (presets, sorted(names))


def test_zip_contains_models(built_extension_zip):
    models_dir = REPO_ROOT / "models"
    models = sorted(
        p.relative_to(REPO_ROOT).as_posix()
        for p in models_dir.rglob("*")
        if p.is_file() and not p.name.startswith(".")
    ) if models_dir.is_dir() else []
    names = _zip_names(built_extension_zip)
    if not models:
        assert not any(n.startswith("models/") for n in names)
        pytest.skip("models/ is empty")
    assert all(m in names for m in models), (models, sorted(names))


def test_zip_manifest_is_the_repository_manifest(built_extension_zip):
    with zipfile.ZipFile(built_extension_zip) as zf:
        shipped = tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))
    assert shipped == bx.read_manifest()


def test_build_extension_command_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "r2et_blender.build_extension", "--out", str(tmp_path)],
        cwd=REPO_ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zip_path = Path(proc.stdout.strip().splitlines()[-1])
    assert zip_path.parent == tmp_path.resolve() and zip_path.is_file()
    assert "__init__.py" in _zip_names(zip_path)


# --- (c) bpy-free imports -------------------------------------------------------------------------


_IMPORT_CHECK = textwrap.dedent(
    """
    import importlib, pkgutil, sys
    import r2et_blender
    import r2et_blender.core
    import r2et_blender.core.skeleton
    import r2et_blender.build_extension
    names = []
    def onerror(name):
        raise ImportError("cannot import " + name)
    for info in pkgutil.walk_packages(r2et_blender.core.__path__, "r2et_blender.core.", onerror=onerror):
        importlib.import_module(info.name)
        names.append(info.name)
    heavy = sorted(m for m in ("bpy", "_bpy") if m in sys.modules)
    print("imported:", " ".join(names))
    if heavy:
        sys.exit("bpy was imported: " + ", ".join(heavy))
    """
)


def test_core_imports_without_bpy():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-c", _IMPORT_CHECK],
        cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "r2et_blender.core.skeleton" in proc.stdout, proc.stdout


# --- (d) versions ---------------------------------------------------------------------------------


def test_manifest_matches_package():
    manifest = bx.read_manifest()
    assert manifest["id"] == "r2et_blender"
    assert manifest["version"] == r2et_blender.__version__
    assert manifest["type"] == "add-on"
    assert manifest["schema_version"] == "1.0.0"


def test_pyproject_matches_package():
    with open(REPO_ROOT / "pyproject.toml", "rb") as fh:
        project = tomllib.load(fh)["project"]
    assert project["version"] == r2et_blender.__version__
    assert project["requires-python"] == "==3.11.*"
