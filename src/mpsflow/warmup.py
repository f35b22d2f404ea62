"""Cold start: a second process compiles the kernels from the other end of the list.

On the first run after installing (or changing) mpsflow, numba compiles some 30
kernels one after the other, in the order the first time step calls them (the
cold start's time: docs/performance.md). numba compiles in one thread, so a second
core sits idle. :func:`compile_worker` starts a second
Python process that compiles the same kernels, with the same argument types,
from the last one backwards, and saves them to numba's on-disk cache. The run
itself loads each kernel the worker has already saved instead of compiling it.
The two meet in the middle; the worker stops at the first kernel it finds in the
cache. Both processes lock numba's cache saves and loads
(:func:`mpsflow.compiled.install_cache_lock`), which keeps them apart.

The list is :data:`SIGNATURES_FILE`: every kernel that a default ``mpsflow run
dam-break`` compiles, in the order of its first compilation, with numba's text
for the argument types. ``python -m mpsflow.warmup record`` rewrites it (in a
fresh cache folder); a test checks that it names exactly the kernels a default
run uses. Other cases call most of the same kernels with the same types, so the
worker helps them too; a kernel the list does not hold is compiled by the run, as
before.

The worker starts only where it can help: on a cold cache, with at least two
usable cores, and where ``MPSFLOW_COMPILE_WORKER`` is not ``0``.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from numba.core import event, types

from .compiled import PACKAGE_DIR, install_cache_lock

#: The kernels of a default dam-break run, in the order they are first compiled.
SIGNATURES_FILE: Path = PACKAGE_DIR / "data" / "kernel_signatures.json"

#: Set to ``0`` to run without the background compile.
WORKER_ENV: str = "MPSFLOW_COMPILE_WORKER"


@dataclass(frozen=True)
class KernelSignature:
    """One compiled kernel: ``module.function`` and numba's text of its argument types."""

    module: str
    function: str
    args: str

    def dispatcher(self) -> Any:
        """The numba dispatcher this entry names (importing its module)."""
        return getattr(importlib.import_module(self.module), self.function)

    def arg_types(self) -> tuple[types.Type, ...]:
        """The argument types, parsed from their text as numba parses signature strings."""
        parsed = eval(self.args, {"__builtins__": {}}, vars(types))  # noqa: S307 (package data)
        return tuple(parsed)


def load_signatures(path: Path = SIGNATURES_FILE) -> list[KernelSignature]:
    """The entries of a signature list written by :func:`save_signatures`."""
    return [KernelSignature(**entry) for entry in json.loads(path.read_text())]


def save_signatures(entries: list[KernelSignature], path: Path = SIGNATURES_FILE) -> None:
    """Write ``entries`` as a JSON list, one object per kernel, in their order."""
    path.write_text(json.dumps([asdict(e) for e in entries], indent=1) + "\n")


def is_cached(entry: KernelSignature) -> bool | None:
    """Whether numba's on-disk cache holds ``entry`` for this machine and these sources.

    Reads the kernel's cache index only (no machine code is loaded). ``None``
    where this numba keeps its cache in a way this function does not know.
    """
    dispatcher = entry.dispatcher()
    try:
        cache = dispatcher._cache
        key = cache._index_key(entry.arg_types(), dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except AttributeError:
        return None


def compile_backwards(entries: list[KernelSignature]) -> list[KernelSignature]:
    """Compile ``entries`` from the last one back, stopping at the first one already cached.

    Each compiled kernel is saved to numba's cache as it is done. Returns the
    entries compiled, in the order they were compiled.
    """
    compiled: list[KernelSignature] = []
    for entry in reversed(entries):
        if is_cached(entry) is not False:
            break
        entry.dispatcher().compile(entry.arg_types())
        compiled.append(entry)
    return compiled


def _usable_cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def worker_wanted(entries: list[KernelSignature]) -> bool:
    """Whether a background compile would help: cold cache, two cores, not switched off."""
    if os.environ.get(WORKER_ENV, "1") == "0" or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return False
    if not entries or _usable_cores() < 2:
        return False
    return is_cached(entries[-1]) is False


@contextlib.contextmanager
def compile_worker(path: Path = SIGNATURES_FILE) -> Iterator[subprocess.Popen | None]:
    """Run the block with a background process compiling the kernels of ``path`` backwards.

    Yields the worker process, or ``None`` where none is started (see
    :func:`worker_wanted`). Where it starts one, it first locks this process's cache
    saves and loads (:func:`mpsflow.compiled.install_cache_lock`, for the rest of the
    process). On leaving the block the worker is stopped if it is still compiling;
    whatever it saved stays in the cache.
    """
    try:
        entries = load_signatures(path)
        wanted = worker_wanted(entries)
    except (OSError, ValueError, TypeError, AttributeError, ImportError, NameError,
            SyntaxError):
        wanted = False  # an unreadable or stale list only costs the speed-up
    worker = None
    if wanted:
        install_cache_lock()  # this process and the worker share the cache from now on
        worker = subprocess.Popen(  # noqa: S603 (this interpreter, this module)
            [sys.executable, "-m", "mpsflow.warmup", "compile", str(path)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield worker
    finally:
        if worker is not None and worker.poll() is None:
            worker.terminate()
            worker.wait()


def record_compile_order(work: Callable[[], object]) -> list[KernelSignature]:
    """Run ``work`` and list the mpsflow kernels it compiles, in order, with their types.

    Only kernels compiled from the top (not helpers compiled while typing a
    kernel) are listed; kernels loaded from the cache are not seen, so run this
    on an empty cache.
    """
    order: list[KernelSignature] = []

    class Recorder(event.Listener):
        depth = 0

        def on_start(self, ev: event.Event) -> None:
            function = ev.data["dispatcher"].py_func
            if self.depth == 0 and function.__module__.startswith("mpsflow."):
                order.append(KernelSignature(function.__module__, function.__qualname__,
                                             repr(tuple(ev.data["args"]))))
            self.depth += 1

        def on_end(self, ev: event.Event) -> None:
            self.depth -= 1

    with event.install_listener("numba:compile", Recorder()):
        work()
    return order


def default_run() -> None:
    """A two-step default dam-break run, as ``mpsflow run dam-break`` makes (no output kept)."""
    from .cases import case_config
    from .simulation import Simulation

    config = case_config("dam-break", ["time.end_time=1e-4"])
    with tempfile.TemporaryDirectory() as out:
        Simulation(config).run(out_dir=Path(out), overwrite=True)


def _main(argv: list[str]) -> None:
    """``compile [FILE]``: the worker. ``record [FILE]``: rewrite the list on an empty cache."""
    command = argv[0] if argv else ""
    path = Path(argv[1]) if len(argv) > 1 else SIGNATURES_FILE
    if command == "compile":
        install_cache_lock()
        compile_backwards(load_signatures(path))
    elif command == "record":  # on an empty cache, in a new process
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache, **{WORKER_ENV: "0"})
            subprocess.run([sys.executable, "-m", "mpsflow.warmup", "record-here", str(path)],
                           env=env, check=True)
    elif command == "record-here":
        entries = record_compile_order(default_run)
        if not entries:
            raise SystemExit("no kernel was compiled: record on an empty numba cache")
        save_signatures(entries, path)
        print(f"{len(entries)} kernels written to {path}")
    else:
        raise SystemExit("usage: python -m mpsflow.warmup {compile|record} [FILE]")


if __name__ == "__main__":
    _main(sys.argv[1:])
