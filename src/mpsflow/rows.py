"""Reading rows of (N, d) particle arrays inside compiled loops, and index arrays for them.

Every per-particle and per-pair loop of the package reads positions and velocities
through these helpers: a row's components (:func:`row_components`), the difference of
two rows (:func:`pair_difference`) and their squared distance
(:func:`squared_distance`, :func:`squared_distance_rows`), each with a fixed number of
components (x, y, z; 0 beyond d) and no loop over the dimension, so that LLVM makes
one loop per dimension and runs the neighbour loops in SIMD lanes. They are inlined
into the kernels that call them (``inline="always"``). :func:`unsigned` hands index
arrays to those kernels as unsigned integers.

Invariant: a pair's squared distance is computed the same way, bit for bit, by every
kernel compiled without :data:`mpsflow.compiled.FASTMATH` (the neighbour search and its
filters), so that a pair's membership in a list does not depend on the loop that
tested it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def unsigned(a: np.ndarray) -> np.ndarray:
    """A non-negative integer array viewed (no copy) as the unsigned type of its width.

    numba checks every array access through a signed index for a negative,
    wrap-around value; through an unsigned index it does not. Pair lists are
    handed out unsigned for that reason.
    """
    return a.view(np.dtype(f"u{a.dtype.itemsize}"))


@njit(cache=True, inline="always")
def squared_distance_rows(a, i, b, j):
    """|b_j - a_i|^2 of row i of ``a`` and row j of ``b`` (position arrays), in any dimension."""
    r2 = 0.0
    for k in range(a.shape[1]):
        dx = b[j, k] - a[i, k]
        r2 += dx * dx
    return r2


@njit(cache=True, inline="always")
def pair_difference(field, i, j):
    """Components (x, y, z) of f_j - f_i for rows i, j of an (N, d) array, d = 1, 2 or 3
    (positions, velocities); the components beyond d are 0.

    A fixed number of components, with no loop over the dimension, lets LLVM run the
    neighbour loops that call it in SIMD lanes (with :data:`mpsflow.compiled.FASTMATH`
    for their sums): the tests on d do not change inside a loop, so the compiler makes
    one loop per dimension.
    """
    d = field.shape[1]
    dx = field[j, 0] - field[i, 0]
    dy = field[j, 1] - field[i, 1] if d > 1 else 0.0
    dz = field[j, 2] - field[i, 2] if d > 2 else 0.0
    return dx, dy, dz


@njit(cache=True, inline="always")
def squared_distance(position, i, j):
    """|r_j - r_i|^2 of particles i and j (rows of a 1D, 2D or 3D ``position`` array).

    In a kernel compiled without :data:`mpsflow.compiled.FASTMATH` (the pair search and
    the sub-list filter, so that a pair's membership does not depend on the loop it was
    tested in) it is, bit for bit, the value of :func:`squared_distance_rows` and of
    :func:`mpsflow.neighbors._candidate_inside`'s distance; with it, LLVM may fuse a
    multiply-add.
    """
    dx, dy, dz = pair_difference(position, i, j)
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, inline="always")
def row_components(field, i):  # noqa: ANN001, ANN201
    """Components (x, y, z) of row i of an (N, d) array, d = 1, 2 or 3; 0 beyond d.

    The per-particle screens read rows through it rather than looping over the
    dimension, so that their loops run in SIMD lanes (the tests on d are the same for
    every row: LLVM makes one loop per dimension), as the neighbour loops do with
    :func:`pair_difference`.
    """
    d = field.shape[1]
    x = field[i, 0]
    y = field[i, 1] if d > 1 else 0.0
    z = field[i, 2] if d > 2 else 0.0
    return x, y, z
