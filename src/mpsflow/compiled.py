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

import hashlib
from pathlib import Path

from numba.core import caching

#: numba fastmath flags of the neighbour and matrix-row loops.
FASTMATH: set[str] = {"reassoc", "contract"}  # numba takes a set (not a frozenset)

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
    """
    mixin = getattr(caching, "_SourceFileBackedLocatorMixin", None)
    original = getattr(mixin, "get_source_stamp", None)
    if original is None or getattr(original, "_mpsflow", False):
        return

    def get_source_stamp(self):  # noqa: ANN001, ANN202
        stamp = original(self)
        in_package = Path(getattr(self, "_py_file", "")).resolve().is_relative_to(PACKAGE_DIR)
        return (stamp, SOURCE_FINGERPRINT) if in_package else stamp

    get_source_stamp._mpsflow = True
    mixin.get_source_stamp = get_source_stamp


_install_package_wide_cache_stamp()
