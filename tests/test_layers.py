"""The package's layers, read from its imports (docs/architecture.md).

    model -> solve -> sweep -> tuning -> optimal -> reliability -> reports -> cli

Each layer imports only from layers before it; `io`, `plots` and `progress` are leaves
that any layer but `model` may use; nothing imports the CLI; no module imports a private
name (`_x`) from another package; no two modules import each other, directly or around
a circle; and no module of the package imports one of its own at function level (every
dependency visible at the top of the file).  The package's `__init__.py` (the public
API), `_runtime.py` and `_deprecated.py` (the old paths) stand outside the layers.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "tether_jax"
LAYERS = ("model", "solve", "sweep", "tuning", "optimal", "reliability", "reports", "cli")
LEAVES = ("io", "plots", "progress", "version")
OUTSIDE = ("__init__", "_runtime", "_deprecated")


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name or "__init__"] = path
    return out


MODULES = _modules()


def _package(module: str) -> str:
    return module.split(".")[0]


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str | None:
    """The package-relative name a `from ... import` refers to (None: outside)."""
    if node.level == 0:
        if not (node.module or "").startswith("tether_jax"):
            return None
        return (node.module or "").removeprefix("tether_jax").lstrip(".") or "__init__"
    parts = module.split(".") if module != "__init__" else []
    if path.name != "__init__.py":
        parts = parts[:-1]
    parts = parts[: len(parts) - (node.level - 1)] if node.level > 1 else parts
    return ".".join(parts + ([node.module] if node.module else [])) or "__init__"


def _imports(module: str, path: Path):
    """(imported module, names, top level?) for each import of the package's own code."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, path, node)
            if target is None:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}" if target != "__init__" else alias.name
                if sub in MODULES:  # `from . import x`: the module x
                    yield sub, (), id(node) in top
                else:
                    yield target, (alias.name,), id(node) in top
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("tether_jax."):
                    yield alias.name.removeprefix("tether_jax."), (), id(node) in top


def _rank(module: str) -> int | None:
    pkg = _package(module)
    return LAYERS.index(pkg) if pkg in LAYERS else None


EDGES = {m: list(_imports(m, p)) for m, p in MODULES.items()}


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _package(m) not in OUTSIDE))
def test_imports_follow_the_layers(module):
    mine = _rank(module)
    for target, _, _ in EDGES[module]:
        pkg = _package(target)
        if pkg in OUTSIDE or pkg == _package(module):
            continue
        if pkg in LEAVES:
            assert _package(module) != "model", f"{module} (model) imports the leaf {target}"
            continue
        assert _rank(target) is not None, f"{module} imports {target}: not a layer"
        if _package(module) in LEAVES:
            raise AssertionError(f"the leaf {module} imports {target}")
        assert _rank(target) < mine, (
            f"{module} ({LAYERS[mine]}) imports {target} ({pkg}): against {' -> '.join(LAYERS)}"
        )


def test_no_private_name_crosses_a_package():
    bad = []
    for module, edges in EDGES.items():
        if _package(module) in OUTSIDE:
            continue
        for target, names, _ in edges:
            if _package(target) == _package(module):
                continue
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            private_module = [p for p in target.split(".")[1:] if p.startswith("_")]
            if private or private_module:
                bad.append(f"{module} imports {target}: {private or private_module}")
    assert not bad, "\n".join(bad)


def test_no_import_circles():
    graph = {m: {t for t, _, _ in e if t in MODULES and t != m} for m, e in EDGES.items()}
    for m in graph:  # the public API and the old paths may import everything
        if _package(m) in OUTSIDE:
            graph[m] = set()
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for t in graph[m]:
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack + [m, t]))
            if t not in state:
                visit(t, stack + [m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_every_own_import_is_at_the_top_of_its_file():
    late = []
    for module, edges in EDGES.items():
        if _package(module) in OUTSIDE:
            continue
        for target, names, top in edges:
            if not top and target != "sweep.cluster":  # Dask: imported only with --cluster
                late.append(f"{module}: {target} {names}")
    assert not late, "\n".join(late)


def test_the_layers_exist_as_folders():
    for layer in LAYERS:
        assert (ROOT / layer / "__init__.py").is_file(), layer
    assert not [p.name for p in ROOT.glob("*.py") if p.stem not in LEAVES + OUTSIDE]
