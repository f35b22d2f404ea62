"""Time each statement of one mpsflow function inside real dam-break steps.

A kernel timed on its own runs with its data in the caches, and the interpreter's own
data (code objects, dictionaries, numpy's dispatch tables) too. Inside a step the kernels
before it have streamed megabytes through the caches, and a numpy statement on a
20,000-element array, or scipy's CSR constructor, then costs 10-200 us of mostly
interpreter work. This script measures that directly: it rewrites the function named on
the command line with a clock reading before each of its statements (at every nesting
level: the body of a ``with``, ``if`` or ``for`` is timed statement by statement, the
header line gets what is left), runs steps of the dam break and prints the time per step
of every statement, in source order. The statements' times are inclusive: a call counts
the whole callee.

    python benchmarks/statement_times.py mpsflow.pressure.ppe:assemble_ppe
    python benchmarks/statement_times.py mpsflow.integrator:advance --threads 2
    python benchmarks/statement_times.py mpsflow.simulation:Simulation._step \\
        --checkpoint flow/checkpoint.npz --steps 100

Only the named function is rewritten (the rest of mpsflow runs as it is); the reading of
the clock adds about 0.2 us per statement. It finds the function by name in every module
of mpsflow that imported it, so calls through ``from .ppe import assemble_ppe`` are
timed too.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import inspect
import sys
import textwrap
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numba


class _Clock:
    """Adds the time since the last mark to the statement marked then."""

    def __init__(self) -> None:
        self.seconds: dict[int, float] = defaultdict(float)
        self.current: int | None = None
        self.since = 0.0

    def mark(self, line: int | None) -> None:
        now = time.perf_counter()
        if self.current is not None:
            self.seconds[self.current] += now - self.since
        self.current = line
        self.since = time.perf_counter()


class _Marker(ast.NodeTransformer):
    """Puts ``__clock__.mark(lineno)`` before every statement of every block."""

    def _marked(self, body: list[ast.stmt]) -> list[ast.stmt]:
        out: list[ast.stmt] = []
        for stmt in body:
            self.visit(stmt)
            call = ast.parse(f"__clock__.mark({stmt.lineno})").body[0]
            out += [ast.copy_location(call, stmt), stmt]
        return out

    def visit_Module(self, node: ast.Module) -> ast.Module:  # noqa: N802 (ast's naming)
        for stmt in node.body:  # the definition itself is not timed, only its body
            self.visit(stmt)
        return node

    def generic_visit(self, node: ast.AST) -> ast.AST:
        for field in ("body", "orelse", "finalbody"):
            block = getattr(node, field, None)
            if isinstance(block, list) and block and isinstance(block[0], ast.stmt):
                if isinstance(node, ast.FunctionDef) and field == "body":
                    doc = ast.get_docstring(node, clean=False) is not None
                    setattr(node, field, block[:1] + self._marked(block[1:]) if doc
                            else self._marked(block))
                else:
                    setattr(node, field, self._marked(block))
        if isinstance(node, ast.Try):
            for handler in node.handlers:
                handler.body = self._marked(handler.body)
        return node


def instrument(target: str) -> tuple[_Clock, list[str], int]:
    """Replace ``module:qualified.name`` by a copy with marks; return the clock, the
    function's source lines and its first line number."""
    module_name, qualname = target.split(":")
    module = importlib.import_module(module_name)
    owner: Any = module
    for part in qualname.split(".")[:-1]:
        owner = getattr(owner, part)
    name = qualname.split(".")[-1]
    original = getattr(owner, name)
    lines, first = inspect.getsourcelines(original)
    tree = ast.parse(textwrap.dedent("".join(lines)))
    ast.increment_lineno(tree, first - 1)
    tree = ast.fix_missing_locations(_Marker().visit(tree))
    clock = _Clock()
    scope = dict(vars(module))
    scope["__clock__"] = clock
    exec(compile(tree, inspect.getsourcefile(original) or "<source>", "exec"), scope)
    marked = scope[name]
    wrapper = type(marked) if isinstance(marked, (classmethod, staticmethod)) else None
    body: Callable[..., Any] = marked.__func__ if wrapper else marked

    def timed(*args: Any, **kwargs: Any) -> Any:
        try:
            return body(*args, **kwargs)
        finally:
            clock.mark(None)

    # a class or static method goes back into its class as one
    setattr(owner, name, wrapper(timed) if wrapper else timed)
    for other in list(sys.modules.values()):  # modules that imported it by name
        if (other is not None and other is not owner
                and getattr(other, "__name__", "").startswith("mpsflow")
                and getattr(other, name, None) is original):
            setattr(other, name, timed)
    return clock, lines, first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("target", help="module:function or module:Class.method of mpsflow")
    parser.add_argument("--size", type=int, default=20000, help="particles (about)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40, help="timed steps")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    parser.add_argument("--checkpoint", default=None, help="start from this checkpoint")
    args = parser.parse_args()
    numba.set_num_threads(args.threads)
    clock, lines, first = instrument(args.target)
    from mpsflow.cases import case_config
    from mpsflow.simulation import Simulation

    sim = (Simulation.from_checkpoint(args.checkpoint) if args.checkpoint else
           Simulation(case_config("dam-break", {"particles.target_count": args.size})))
    for _ in range(args.warmup):
        sim.step()
    clock.seconds.clear()
    start = time.perf_counter()
    for _ in range(args.steps):
        sim.step()
    step = (time.perf_counter() - start) / args.steps
    print(f"{args.target}: {sim.state.n} particles, {args.threads} thread(s), "
          f"{args.steps} steps of {step * 1e3:.2f} ms; us per step of each statement")
    for line in sorted(clock.seconds):
        text = lines[line - first].strip()
        print(f"{clock.seconds[line] / args.steps * 1e6:10.1f}  {line:5d}  {text[:70]}")
    print(f"{sum(clock.seconds.values()) / args.steps * 1e6:10.1f}  in all")


if __name__ == "__main__":
    main()
