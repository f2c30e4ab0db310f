"""House order, checked from the source itself: one-way dependencies, no import cycles, sizes.

The rules of ARCHITECTURE.md that a reader relies on when finding their way: ``firmware_link`` and
``perception`` import nothing from ``models`` or ``robot``; ``models`` nothing from ``robot``; no
module imports itself back through another (also not from inside a function); no module over
:data:`MODULE_LINES` lines and no function over :data:`FUNCTION_LINES` lines unless its docstring
says why ("Long because ...").
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("perception", "firmware_link", "models", "robot")
#: What each package may import of the others (robot composes them all).
ALLOWED = {
    "perception": set(),
    "firmware_link": set(),
    "models": {"perception"},
    "robot": {"perception", "firmware_link", "models"},
}
MODULE_LINES = 620
FUNCTION_LINES = 80
REASON = "Long because"


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports, at module level or inside a function, resolved to MODULES."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {id(n) for stmt in ast.walk(tree)
                   if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test)
                   for n in ast.walk(stmt)}
    ancestors = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
    for node in ast.walk(tree):
        if id(node) in typing_only:  # annotations only: nothing is imported at run time
            continue
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            # the longest prefix that is one of our modules
            parts = t.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in MODULES:
                    # a module's own packages are imported before it anyway
                    if cand != name and cand not in ancestors:
                        found.add(cand)
                    break
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_the_scan_sees_the_packages() -> None:
    # a scan that found nothing would pass every rule below
    assert len(MODULES) > 80
    assert "perception.terrain" in GRAPH["robot.pipeline"]


@pytest.mark.parametrize("pkg", PACKAGES)
def test_dependencies_point_one_way(pkg: str) -> None:
    bad = sorted(
        f"{name} imports {dep}"
        for name, deps in GRAPH.items() if name.split(".")[0] == pkg
        for dep in deps
        if dep.split(".")[0] != pkg and dep.split(".")[0] not in ALLOWED[pkg]
    )
    assert not bad, "\n".join(bad)


def test_no_import_cycles() -> None:
    # a package's __init__ importing its own submodules is how a package re-exports; a cycle
    # needs an edge back up into the package from below, which the graph keeps
    index = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:  # Tarjan, recursive: the graph is small
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            strongconnect(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def _long_functions() -> list[str]:
    out = []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > FUNCTION_LINES and REASON not in (ast.get_docstring(node) or ""):
                    out.append(f"{name}.{node.name}: {n} lines")
    return out


def test_no_function_is_long_without_a_reason() -> None:
    long = _long_functions()
    assert not long, "\n".join(long)


def test_no_module_is_long_without_a_reason() -> None:
    long = []
    for name, path in MODULES.items():
        n = len(path.read_text().splitlines())
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        if n > MODULE_LINES and REASON not in doc:
            long.append(f"{name}: {n} lines")
    assert not long, "\n".join(long)


def test_every_module_says_what_it_is_for() -> None:
    missing = [name for name, path in MODULES.items()
               if path.stat().st_size and not ast.get_docstring(ast.parse(path.read_text()))]
    assert not missing, "modules without a docstring: " + ", ".join(missing)


def test_the_core_does_not_import_the_tools() -> None:
    # benchmarks, evaluations and CLI front ends build on the pipeline, never the reverse
    # (the entry point robot.cli composes them; it reaches each command by its module name)
    bad = sorted(f"{name} imports {dep}" for name, deps in GRAPH.items()
                 if ".tools" not in name and name != "robot.cli"
                 for dep in deps if ".tools" in dep)
    assert not bad, "\n".join(bad)


def test_the_host_link_driver_knows_no_simulated_base() -> None:
    # the simulated schemes (pty://, loop://) reach the driver through the link URL registry,
    # as sim:// reaches perception.camera
    simulated = {"firmware_link.simbase", "firmware_link.sim_transports", "firmware_link.emulator"}
    for name in ("firmware_link.link", "firmware_link.transports", "firmware_link.protocol"):
        assert not GRAPH[name] & simulated, f"{name} imports {GRAPH[name] & simulated}"
