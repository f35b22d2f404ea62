"""Compilation options shared by the compiled (numba) loops.

:data:`FASTMATH` lets LLVM reassociate floating-point sums and fuse multiply-adds
(``reassoc``, ``contract``), so that a sum over a particle's neighbours or over a
matrix row is computed in SIMD lanes (gathers of the neighbours' values) instead
of one term after the other. Nothing else is relaxed: NaN and infinity keep
their IEEE meaning (the health checks rely on a NaN propagating), and signed
zeros are kept. A row's sum still has one fixed order for a given machine, so
results stay independent of the thread count; they change by round-off
(a few 1e-16 relative) against a term-by-term sum.

Measured on the flowing 20k dam break (one thread): viscous Laplacian 4.0 ->
1.7 ms, PPE matrix-vector product 0.27 -> 0.19 ms.
"""

from __future__ import annotations

#: numba fastmath flags of the neighbour and matrix-row loops.
FASTMATH: set[str] = {"reassoc", "contract"}  # numba takes a set (not a frozenset)
