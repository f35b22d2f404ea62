"""Compilation options shared by the compiled (numba) loops, and their on-disk cache.

:data:`FASTMATH` lets LLVM reassociate floating-point sums and fuse multiply-adds
(``reassoc``, ``contract``), so that a sum over a particle's neighbours or over a
matrix row is computed in SIMD lanes (gathers of the neighbours' values) instead
of one term after the other. Nothing else is relaxed: NaN and infinity keep
their IEEE meaning (the health checks rely on a NaN propagating), and signed
zeros are kept. A row's sum still has one fixed order for a given machine, so
results stay independent of the thread count; they change by round-off
(a few 1e-16 relative) against a term-by-term sum.

Measured on the flowing 20k dam break (one thread): PPE matrix-vector product
0.27 -> 0.21 ms; viscous Laplacian 4.05 -> 2.26 ms (1.67 ms with
:func:`mpsflow.neighbors.pair_difference`'s dimension tests).
"""

from __future__ import annotations

import contextlib
import hashlib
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
#: kernels' work is all in their ``prange`` loops. Measured on a cold two-step dam-break
#: run (alternated, 2-core EPYC): 99 -> 94 compilations, 50.1 / 47.7 -> 47.0 / 44.2 s.
PARALLEL: ParallelOptions = ParallelOptions({
    "prange": True, "comprehension": False, "reduction": False, "inplace_binop": False,
    "setitem": False, "numpy": False, "stencil": False, "fusion": False})

PACKAGE_DIR: Path = Path(__file__).resolve().parent


def source_fingerprint(package_dir: Path = PACKAGE_DIR) -> str:
    """SHA-256 of every Python source file of the package (paths and contents)."""
    digest = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        digest.update(str(path.relative_to(package_dir)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


#: The fingerprint of this installation's sources, computed once at import.
SOURCE_FINGERPRINT: str = source_fingerprint()


def _install_package_wide_cache_stamp() -> None:
    """Make numba's on-disk cache of every mpsflow kernel depend on all mpsflow sources.

    numba keys a cached kernel on its own source file only, but the kernels inline
    helpers from other files (``pair_difference``, the kernel functions, the sweeps'
    row loops). After a change to a helper alone, as a ``git pull`` into an editable
    install makes, the cache would keep loading kernels compiled against the old
    helper. Measured in the fifth performance pass: the PPE assembly ran with the
    previous ``pair_difference`` for an hour, and a study's result differed from a
    clean build. With the fingerprint in the stamp, any change to any mpsflow source
    recompiles every mpsflow kernel once. Other packages' kernels are not touched.
    If numba's internals change, caching falls back to numba's own behaviour.

    A second copy of the package imported into the same process (as
    ``benchmarks/ab_step.py`` imports a baseline tree) adds its own folder and
    fingerprint to the same patch, so each copy's kernels carry their own.
    """
    mixin = getattr(caching, "_SourceFileBackedLocatorMixin", None)
    installed = getattr(mixin, "get_source_stamp", None)
    if installed is None:
        return
    packages = getattr(installed, "_mpsflow_packages", None)
    if packages is not None:  # patched by another copy of the package
        packages[PACKAGE_DIR] = SOURCE_FINGERPRINT
        return
    packages = {PACKAGE_DIR: SOURCE_FINGERPRINT}

    def get_source_stamp(self):  # noqa: ANN001, ANN202
        stamp = installed(self)
        path = Path(getattr(self, "_py_file", "")).resolve()
        for folder, fingerprint in packages.items():
            if path.is_relative_to(folder):
                return stamp, fingerprint
        return stamp

    get_source_stamp._mpsflow_packages = packages
    mixin.get_source_stamp = get_source_stamp


_install_package_wide_cache_stamp()


#: Name of the lock file, in each numba cache folder, that serialises its saves and loads.
CACHE_LOCK_NAME: str = "mpsflow-cache.lock"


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


def _install_cache_lock() -> None:
    """Make numba's cache safe when two processes fill one cache folder at once.

    numba saves a compiled kernel by reading the function's index file, adding the
    signature with the first free data-file number, writing the index, then the
    data file. Two processes saving two signatures of one function at the same
    moment can both pick data file 1: the index then names one signature and the
    file holds the other's machine code. And a load between a save's index and
    data writes reads whatever data file 1 held before, possibly a kernel compiled
    from older sources (numba leaves stale data files to be overwritten). The
    background compile of :mod:`mpsflow.warmup` makes two processes fill one cache
    on every cold start, so every save and load of an index entry with its data
    file runs under :func:`cache_folder_lock` (microseconds when uncontended).
    """
    cache_file = caching.IndexDataCacheFile
    for name in ("save", "load"):
        original = getattr(cache_file, name, None)
        if original is None or getattr(original, "_mpsflow", False):
            continue

        def locked(self, *args, _original=original):  # noqa: ANN001, ANN002, ANN202
            with cache_folder_lock(getattr(self, "_cache_path", "")):
                return _original(self, *args)

        locked._mpsflow = True
        setattr(cache_file, name, locked)


_install_cache_lock()
