"""The package's shape (docs/architecture.md): no import cycles, at most six floors of units (the top-level modules
and the subpackages core/, estimators/, frontend/, data/, lab/), the library never imports the lab, checks.py
imports nothing from the package, and every module says what it exports."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "qreg3d"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path) -> set[str]:
    """Package modules that ``name`` imports anywhere in its file (module level or inside functions)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            # "from . import api" imports the module qreg3d.api; "from . import __version__" the package itself
            subs = [f"{target}.{a.name}" for a in node.names]
            candidates = [s for s in subs if s in MODULES]
            if len(candidates) < len(subs):
                candidates.append(target)
        elif isinstance(node, ast.Import):
            candidates = [a.name for a in node.names]
        else:
            continue
        out.update(c for c in candidates if c in MODULES and c != name)
    return out


# Old module paths kept for one release (re-exports of the moved modules; tests/test_shims.py).
SHIMS = {"qreg3d.features", "qreg3d.bench", "qreg3d.train", "qreg3d.torch_solver", "qreg3d.learned"}
APPS = {"qreg3d.cli"}  # the command line sits above both the library and the lab
# The console script's shim above the command line: installs the Ctrl-C handler, then imports qreg3d.cli (so that a
# Ctrl-C during cli's seconds of imports exits 130 in one line, docs/bench.md). Not a floor of jobs.
ENTRY = {"qreg3d.__main__"}
MAX_FLOORS = 6


def _unit(name: str) -> str:
    """qreg3d.core.scoring -> qreg3d.core; qreg3d.api -> qreg3d.api; qreg3d -> qreg3d."""
    parts = name.split(".")
    if len(parts) > 2 or (len(parts) == 2 and (PACKAGE / parts[1]).is_dir()):
        return ".".join(parts[:2])
    return name


def _unit_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        if name in SHIMS | ENTRY:
            continue
        deps = {_unit(d) for d in _imports(name, path) if d not in SHIMS}
        graph.setdefault(_unit(name), set()).update(deps - {_unit(name)})
    return graph


def test_at_most_six_floors_of_units_and_no_unit_cycle():
    graph, floor = _unit_graph(), {}

    def height(u, seen=()):
        assert u not in seen, "unit cycle: " + " -> ".join((*seen, u))
        if u not in floor:
            floor[u] = 1 + max((height(d, (*seen, u)) for d in graph.get(u, ())), default=-1)
        return floor[u]

    for u in sorted(graph):
        height(u)
    assert max(floor.values()) + 1 <= MAX_FLOORS, sorted(floor.items(), key=lambda kv: kv[1])


def test_the_library_never_imports_the_lab():
    bad = sorted((n, d) for n, p in MODULES.items() if _unit(n) not in {"qreg3d.lab"} | APPS and n not in SHIMS
                 for d in _imports(n, p) if _unit(d) == "qreg3d.lab")
    assert not bad, f"library modules importing the lab: {bad}"


def test_checks_is_the_ground_floor():
    assert not _imports("qreg3d.checks", MODULES["qreg3d.checks"])


def test_estimators_leave_trust_to_the_trust_step():
    """Trust lives in one place (core/verdict.py, called by api.register): an estimator hands over its pose,
    hypotheses and residuals in its Estimate and imports neither core.confidence nor core.verdict (issue 20)."""
    bad = sorted((n, d) for n, p in MODULES.items() if n.startswith("qreg3d.estimators")
                 for d in _imports(n, p) if d in {"qreg3d.core.confidence", "qreg3d.core.verdict"})
    assert not bad, f"estimators importing the trust step: {bad}"


def test_the_import_graph_has_no_cycle():
    graph = {name: _imports(name, path) for name, path in MODULES.items()}
    # a package's __init__ re-exporting its submodules is not a cycle of jobs: drop edges into parents
    for name, deps in graph.items():
        graph[name] = {d for d in deps if not name.startswith(d + ".")}
    state, stack = {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == "open":
                cycle = stack[stack.index(d):] + [d]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[n] = "done"

    for n in sorted(graph):
        if n not in state:
            visit(n)


@pytest.mark.parametrize("name", sorted(n for n, p in MODULES.items() if p.name != "__init__.py"))
def test_every_module_declares_all_and_its_names_exist(name):
    tree = ast.parse(MODULES[name].read_text())
    declared = [n for n in tree.body if isinstance(n, ast.Assign)
                and any(getattr(t, "id", None) == "__all__" for t in n.targets)]
    assert declared, f"{name} has no __all__"
    if name.startswith("qreg3d.frontend.learned") or name in ("qreg3d.lab.train", "qreg3d.core.torch_solver"):
        pytest.importorskip("torch")
    module = importlib.import_module(name)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names what it does not define: {missing}"
