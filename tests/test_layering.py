"""The package's layering, read from the sources (ast, nothing is imported): the import graph of
``r2et_blender`` has no circle, ``core`` imports neither bpy nor torch (directly or through what
importing it loads), and the add-on (what ships in the extension zip) imports nothing from the
tools (training, the evaluation, dataset building, the character builder, the demo and its figure
renderers, the zip builder, the speed scripts).

Every import counts, also those inside functions (they run when the function does); imports under
``if TYPE_CHECKING:`` count too. ``cli.py`` starts its tool subprograms by module name
(``importlib``, with a one-line error when the tool is absent), which is no import here.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from r2et_blender import build_extension as bx

PACKAGE_DIR = Path(bx.__file__).resolve().parent
PACKAGE = PACKAGE_DIR.name


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE_DIR.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py")) if "__pycache__" not in p.parts}


MODULES = _modules()


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(module: str) -> list[tuple[str, bool]]:
    """(imported module, at import time?) for every import statement of ``module``; a name
    imported from a package counts as its submodule when there is one. "At import time" means
    not inside a function or under ``if TYPE_CHECKING:``."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_package = path.name == "__init__.py"
    out: list[tuple[str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False)
                continue
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                visit(child, False)
                continue
            if isinstance(child, ast.Import):
                out.extend((a.name, top) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                target = _resolve(module, is_package, child.level, child.module)
                out.append((target, top))
                for a in child.names:
                    sub = f"{target}.{a.name}"
                    if sub in MODULES:
                        out.append((sub, top))
            visit(child, top)

    visit(tree, True)
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def _internal(name: str) -> str | None:
    """The package module an import names (itself, or the package holding a name), else None."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _edges(only_import_time: bool = False) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for m, imports in GRAPH.items():
        targets = {_internal(t) for t, top in imports if top or not only_import_time}
        edges[m] = {t for t in targets if t is not None and t != m and not m.startswith(t + ".")}
        # (a module importing its own package's __init__ runs nothing new: the package is
        # initialised before its modules)
    return edges


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``edges`` (as a path that starts and ends at the same module), else None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state:
                found = dfs(t)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(edges):
        if m not in state:
            found = dfs(m)
            if found:
                return found
    return None


def _loaded_by(module: str) -> set[str]:
    """Every module (package's or outside) that importing ``module`` loads: the closure of the
    import-time imports (a package's ``__init__`` is loaded with each of its modules)."""
    edges = _edges(only_import_time=True)
    seen: set[str] = set()
    external: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in MODULES)
        todo.extend(edges[m])
        external.update(t.split(".")[0] for t, top in GRAPH[m] if top and _internal(t) is None)
    return seen | external


def test_the_graph_is_read():
    """The reader finds what it must (else the tests below could not fail)."""
    assert f"{PACKAGE}.core.methods" in MODULES and f"{PACKAGE}.r2et.variants" in MODULES
    edges = _edges()
    assert f"{PACKAGE}.core.skeleton" in edges[f"{PACKAGE}.r2et.config"]
    assert f"{PACKAGE}.r2et.variants" in edges[f"{PACKAGE}.core.methods"]  # inside a function
    assert "torch" in _loaded_by(f"{PACKAGE}.r2et.torch_model")
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_no_import_circle():
    circle = _cycle(_edges())
    assert circle is None, " → ".join(circle)


@pytest.mark.parametrize("forbidden", ["bpy", "torch"])
def test_core_imports_neither_bpy_nor_torch(forbidden):
    core = [m for m in MODULES if m == f"{PACKAGE}.core" or m.startswith(f"{PACKAGE}.core.")]
    direct = [f"{m}: {t}" for m in core for t, _top in GRAPH[m] if t.split(".")[0] == forbidden]
    assert not direct, direct
    loading = [m for m in core if forbidden in _loaded_by(m)]
    assert not loading, f"importing these loads {forbidden}: {loading}"


def _is_tool(module: str) -> bool:
    rel = module.split(".")[1:]
    path = "/".join(rel)
    return any(path == t.removesuffix(".py") or path.startswith(t.removesuffix(".py") + "/") for t in bx.TOOL_PATHS)


def test_the_add_on_imports_no_tool():
    tools = {m for m in MODULES if _is_tool(m)}
    assert {f"{PACKAGE}.training.trainer", f"{PACKAGE}.demo", f"{PACKAGE}.build_extension"} <= tools
    offenders = []
    for m in sorted(set(MODULES) - tools):
        for t, _top in GRAPH[m]:
            inner = _internal(t)
            if (inner in tools) or t.split(".")[0] in ("perf", "scripts", "tests"):
                offenders.append(f"{m} imports {t}")
    assert not offenders, offenders
