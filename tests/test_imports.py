"""mpsflow's modules import each other without a circle, and each imports on its own.

The graph has an edge from a module to every mpsflow module it names in an ``import``
or ``from ... import`` statement anywhere in its source (inside functions and under
``TYPE_CHECKING`` too; relative imports resolved): ``from P import x`` leads to the
submodule ``P.x`` when there is one, else to ``P`` itself. (Importing a submodule also
runs its package's ``__init__``; that implicit edge is left out, as a package's
``__init__`` that imports its own submodules is no circle.)
"""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import mpsflow

SOURCE = Path(mpsflow.__file__).parent


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name (``mpsflow.io`` for io/__init__.py)."""
    found = {}
    for path in sorted(SOURCE.rglob("*.py")):
        parts = path.relative_to(SOURCE.parent).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported_by(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The mpsflow modules that module ``name`` (source ``path``) imports."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = (importlib.util.resolve_name("." * node.level + (node.module or ""), package)
                    if node.level else node.module or "")
            for alias in node.names:
                targets.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known
                            else base)
    return {t for t in targets if t in known and t != name}


def import_graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imported_by(name, path, known) for name, path in known.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` as a list of modules (first = last), or None."""
    done: set[str] = set()
    path: list[str] = []
    on_path: set[str] = set()

    def visit(node: str) -> list[str] | None:
        path.append(node)
        on_path.add(node)
        for nxt in sorted(graph[node]):
            if nxt in on_path:
                return [*path[path.index(nxt):], nxt]
            if nxt not in done:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        on_path.discard(node)
        done.add(node)
        return None

    for start in sorted(graph):
        if start not in done:
            found = visit(start)
            if found:
                return found
    return None


def test_the_import_graph_has_no_circle() -> None:
    graph = import_graph()
    assert "mpsflow.simulation" in graph["mpsflow.cli"]  # the graph sees the imports
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle or [])


def test_the_cycle_finder_finds_a_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert find_cycle(graph) == ["a", "b", "c", "a"]
    assert find_cycle({**graph, "c": {"d"}}) is None


def test_checkpoint_and_output_do_not_import_the_simulation() -> None:
    graph = import_graph()
    for name in ("mpsflow.checkpoint", "mpsflow.output", "mpsflow.stateful"):
        assert "mpsflow.simulation" not in graph[name], name


def test_every_module_imports_first_in_a_fresh_interpreter() -> None:
    # one interpreter: before each module, every mpsflow module is dropped from
    # sys.modules, so each is imported first, as a program that starts with it would
    script = """
import importlib, sys
assert not [m for m in sys.modules if m.split(".")[0] == "mpsflow"], "not a fresh interpreter"
for name in sys.argv[1:]:
    for loaded in [m for m in sys.modules if m.split(".")[0] == "mpsflow"]:
        del sys.modules[loaded]
    importlib.import_module(name)
"""
    names = sorted(modules())
    done = subprocess.run([sys.executable, "-c", script, *names], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
