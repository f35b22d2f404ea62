"""Compilation options shared by the compiled (numba) loops, and care of their on-disk cache.

:data:`FASTMATH` lets LLVM reassociate floating-point sums and fuse multiply-adds
(``reassoc``, ``contract``), so that a sum over a particle's neighbours or over a
matrix row is computed in SIMD lanes (gathers of the neighbours' values) instead
of one term after the other. Nothing else is relaxed: NaN and infinity keep
their IEEE meaning (the health checks rely on a NaN propagating), and signed
zeros are kept. A row's sum still has one fixed order for a given machine, so
results stay independent of the thread count; they change by round-off
(a few 1e-16 relative) against a term-by-term sum.

numba's on-disk cache needs two kinds of care, each an explicit call (importing
mpsflow changes nothing in numba):

* :func:`clear_stale_cache` deletes the cached mpsflow kernels when any mpsflow source
  has changed since they were cached. numba checks a cached kernel against its own
  file only, but the kernels inline helpers from other files (:mod:`mpsflow.rows`, the
  kernel functions, the sweeps' row loops). The command line calls it before every
  command, and the test suite before its first test.
* :func:`install_cache_lock` serialises numba's cache saves and loads between
  processes. :func:`mpsflow.warmup.compile_worker` calls it when it starts its second
  compiling process, and that process calls it too.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

from numba.core import caching
from numba.core.cpu import ParallelOptions

try:
    import fcntl
except ImportError:  # not POSIX: numba's cache saves stay unlocked
    fcntl = None  # type: ignore[assignment]

#: numba fastmath flags of the neighbour and matrix-row loops.
FASTMATH: set[str] = {"reassoc", "contract"}  # numba takes a set (not a frozenset)

#: numba's parallel options of every parallel kernel: the explicit ``prange`` loops run
#: in threads, and nothing else is rewritten. With ``parallel=True`` numba also turns
#: each array expression (``np.zeros(n)``, ``a * b``) into a parallel loop of its own,
#: compiled as a separate threaded function, and tries to fuse neighbouring loops; the
#: kernels' work is all in their ``prange`` loops, and fewer functions compile on a cold
#: start.
PARALLEL: ParallelOptions = ParallelOptions({
    "prange": True, "comprehension": False, "reduction": False, "inplace_binop": False,
    "setitem": False, "numpy": False, "stencil": False, "fusion": False})

PACKAGE_DIR: Path = Path(__file__).resolve().parent

#: Name of the file, in each numba cache folder of mpsflow kernels, that holds the
#: fingerprint of the sources those kernels were compiled from.
FINGERPRINT_NAME: str = "mpsflow-sources.sha256"

#: Name of the lock file, in each numba cache folder, that serialises its saves and loads.
CACHE_LOCK_NAME: str = "mpsflow-cache.lock"


def source_fingerprint(package_dir: Path = PACKAGE_DIR) -> str:
    """SHA-256 of every Python source file of the package (paths and contents)."""
    digest = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        digest.update(str(path.relative_to(package_dir)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_folder(source_dir: Path) -> Path | None:
    """The folder where numba caches the kernels of the modules in ``source_dir``, as
    numba's own locators find it (``NUMBA_CACHE_DIR``, ``__pycache__`` or the user's
    cache); None where numba would not cache them or its locators are unknown."""
    sources = sorted(source_dir.glob("*.py"))
    locators = getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None)
    if not sources or locators is None:
        return None
    for locator_class in locators:
        try:
            locator = locator_class.from_function(source_fingerprint, str(sources[0]))
        except (OSError, AttributeError, TypeError):
            continue
        if locator is not None:
            return Path(locator.get_cache_path())
    return None


def clear_stale_cache(package_dir: Path = PACKAGE_DIR) -> int:
    """Delete numba's cached kernels of the package if its sources changed since then.

    numba keys a cached kernel on its own source file only (modification time and
    size), but the kernels inline helpers from other files, so after a change to a
    helper alone (a ``git pull`` into an editable install) the cache would go on loading
    kernels compiled against the old helper. For each cache folder of the package's
    modules, this compares :func:`source_fingerprint` with the one recorded there
    (:data:`FINGERPRINT_NAME`); where they differ, it deletes the folder's index and
    data files of the package's modules (no other file) and records the new
    fingerprint. Nothing in numba is changed; the next run compiles the kernels afresh
    and caches them. Call it before the first kernel runs. Returns the number of files
    deleted.

    A process still running from the older sources can cache a kernel after the
    clean-up; its kernel files are then stale until the next source change.
    """
    fingerprint = source_fingerprint(package_dir)
    deleted = 0
    folders: dict[Path, set[str]] = {}
    for source_dir in sorted({path.parent for path in package_dir.rglob("*.py")}):
        folder = cache_folder(source_dir)
        if folder is not None:
            folders.setdefault(folder, set()).update(p.stem for p in source_dir.glob("*.py"))
    for folder, modules in folders.items():
        record = folder / FINGERPRINT_NAME
        with contextlib.suppress(OSError):
            if record.read_text() == fingerprint:
                continue
        with contextlib.suppress(OSError), cache_folder_lock(str(folder)):
            for path in folder.iterdir():
                if path.suffix in (".nbi", ".nbc") and path.name.split(".", 1)[0] in modules:
                    path.unlink(missing_ok=True)
                    deleted += 1
            partial = record.with_name(f"{record.name}.{os.getpid()}")
            partial.write_text(fingerprint)
            partial.replace(record)
    return deleted


@contextlib.contextmanager
def cache_folder_lock(folder: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the lock file of numba cache folder ``folder``.

    Without ``fcntl`` (not POSIX), without a folder, or where the lock file cannot
    be opened, the block runs unlocked, as numba itself does.
    """
    handle = None
    if fcntl is not None and folder:
        with contextlib.suppress(OSError):
            handle = open(Path(folder) / CACHE_LOCK_NAME, "a")  # noqa: SIM115 (held below)
    if handle is None:
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def install_cache_lock() -> bool:
    """Make numba's cache safe when two processes fill one cache folder at once.

    numba saves a compiled kernel by reading the function's index file, adding the
    signature with the first free data-file number, writing the index, then the
    data file. Two processes saving two signatures of one function at the same
    moment can both pick data file 1: the index then names one signature and the
    file holds the other's machine code. And a load between a save's index and
    data writes reads whatever data file 1 held before, possibly a kernel compiled
    from older sources (numba leaves stale data files to be overwritten). After this
    call every save and load of an index entry with its data file, in this process,
    runs under :func:`cache_folder_lock` (microseconds when uncontended); both
    processes must call it. It changes numba's cache class for the rest of the
    process (every package's kernels), so only the processes that share a cache
    with a concurrent compile call it: the background compile of
    :mod:`mpsflow.warmup` and the run beside it. Idempotent; returns whether the lock
    is in place (False where numba's internals are not the known ones).
    """
    cache_file = getattr(caching, "IndexDataCacheFile", None)
    installed = cache_file is not None
    for name in ("save", "load"):
        original = getattr(cache_file, name, None)
        if original is None:
            installed = False
            continue
        if getattr(original, "_mpsflow", False):
            continue

        def locked(self, *args, _original=original):  # noqa: ANN001, ANN002, ANN202
            with cache_folder_lock(getattr(self, "_cache_path", "")):
                return _original(self, *args)

        locked._mpsflow = True
        setattr(cache_file, name, locked)
    return installed
