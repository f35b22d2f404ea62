"""Ruge-Stueben coarsening: the levels of the AMG hierarchy (equations.md section 7).

:func:`ruge_stuben_levels` builds, bit for bit, the levels of
``pyamg.ruge_stuben_solver(A, max_coarse=..., interpolation="direct")`` with its
default classical strength of connection (theta 0.25, absolute values) and
Ruge-Stueben C/F splitting: each level's matrix A_l, interpolation P_l and
restriction R_l = P_l^T, every array in the same order with the same values.

* The C/F splitting and the direct interpolation's weights are pyamg's own compiled
  kernels (``pyamg.amg_core``), called with the arrays pyamg would pass them.
* The strength of connection, the transposes and the Galerkin product
  A_{l+1} = (R_l A_l) P_l are compiled here. They follow the same order of
  operations as pyamg's and scipy's kernels: strong entries in a row's stored
  order, scipy's linked-list accumulation of a sparse product (each row's columns
  come out in reverse order of their first appearance; exact zeros are dropped).
  So every sum is added in the same order, without fused multiply-adds.

What this saves is pyamg's and scipy's glue around those kernels (an element-wise
product and a COO round trip that only reorder the strength matrix, copies, index
checks) and, in the compiled loops, jumps the processor mispredicts (timings:
docs/performance.md). Every output is allocated to its exact size,
counted first, as pyamg and scipy do: the peak memory of a large run stays where it
was.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from pyamg import amg_core

from ..rows import unsigned
from .csr import CSRArrays

#: pyamg's classical strength threshold: a_ij is strong when |a_ij| >= THETA max_k |a_ik|.
THETA: float = 0.25
#: The smallest normal double, where pyamg's strength kernel starts its row maximum.
_DOUBLE_MIN: float = float(np.finfo(np.float64).tiny)
#: pyamg's marks of a coarse (C) point in a splitting.
_C_NODE = 1
#: The interpolation, pyamg's "direct" (cheaper to build than "classical", with about
#: the same CG iterations on the PPE; docs/performance.md).
INTERPOLATION: str = "direct"


class Level(NamedTuple):
    """One level of the hierarchy: its matrix A_l and, above the coarsest, the
    interpolation P_l (rows of level l, columns of level l+1) and the restriction
    R_l = P_l^T; pointers and column indices int32 (pyamg's kernels' type), values
    float64."""

    A: CSRArrays
    P: CSRArrays | None
    R: CSRArrays | None


@njit(cache=True)
def _strength(ptr, idx, val, theta):  # noqa: ANN001, ANN202
    """Classical strength of connection (pyamg's ``classical_strength_of_connection``,
    norm 'abs', its zero entries eliminated), and the entries of A on it.

    Row i keeps the off-diagonal a_ij with |a_ij| >= theta max_{k != i} |a_ik| (the
    maximum starts at the smallest normal double, as in pyamg) and its diagonal where
    it is not zero, in the row's stored order: the pattern C. Returns

    * C's pointers and columns with A's values there, ordered as scipy's
      ``C.multiply(A)`` (C's values set to 1) stores them, the matrix pyamg's direct
      interpolation reads: C's order, or each row reversed when A or C is not in
      canonical format (strictly increasing columns; scipy's general element-wise
      kernel lists a row's columns from the last inserted);
    * C without its diagonal, columns sorted, the matrix pyamg's splitting reads (its
      ``remove_diagonal`` sorts them).

    Pointers and columns are int32, pyamg's kernels' type.
    """
    n = ptr.shape[0] - 1
    thresholds = np.empty(n)
    c_ptr = np.empty(n + 1, dtype=np.int32)
    s_ptr = np.empty(n + 1, dtype=np.int32)
    c_ptr[0] = 0
    s_ptr[0] = 0
    canonical = True  # A's columns increase in every row
    for i in range(n):  # the counts first: the outputs are allocated to size
        largest = _DOUBLE_MIN
        for k in range(ptr[i], ptr[i + 1]):
            if idx[k] != i:
                largest = max(largest, abs(val[k]))
        threshold = theta * largest
        thresholds[i] = threshold
        nc = 0
        ns = 0
        previous = -1
        for k in range(ptr[i], ptr[i + 1]):  # without jumps: strong and weak entries mix
            j = np.int64(idx[k])
            canonical &= j > previous
            previous = j
            diagonal = j == i
            nc += (val[k] != 0.0) if diagonal else (abs(val[k]) >= threshold)
            ns += (not diagonal) & (abs(val[k]) >= threshold)
        c_ptr[i + 1] = c_ptr[i] + nc
        s_ptr[i + 1] = s_ptr[i] + ns
    # one slot more: every entry is written, and the next one overwrites a weak one
    c_idx = np.empty(c_ptr[n] + 1, dtype=np.int32)
    c_val = np.empty(c_ptr[n] + 1)
    s_idx = np.empty(s_ptr[n] + 1, dtype=np.int32)
    for i in range(n):
        threshold = thresholds[i]
        nc = c_ptr[i]
        ns = s_ptr[i]
        for k in range(ptr[i], ptr[i + 1]):
            j = np.int64(idx[k])
            diagonal = j == i
            c_idx[nc] = j
            c_val[nc] = val[k]
            s_idx[ns] = j
            nc += (val[k] != 0.0) if diagonal else (abs(val[k]) >= threshold)
            ns += (not diagonal) & (abs(val[k]) >= threshold)
    if not canonical:  # (where A is canonical, so is C: its entries in A's order)
        for i in range(n):
            lo, hi = c_ptr[i], c_ptr[i + 1] - 1
            while lo < hi:
                c_idx[lo], c_idx[hi] = c_idx[hi], c_idx[lo]
                c_val[lo], c_val[hi] = c_val[hi], c_val[lo]
                lo += 1
                hi -= 1
            for k in range(s_ptr[i] + 1, s_ptr[i + 1]):  # insertion sort
                j = s_idx[k]
                pos = k
                while pos > s_ptr[i] and s_idx[pos - 1] > j:
                    s_idx[pos] = s_idx[pos - 1]
                    pos -= 1
                s_idx[pos] = j
    return c_ptr, c_idx[:-1], c_val[:-1], s_ptr, s_idx[:-1]


@njit(cache=True)
def _transpose(ptr, idx, val, n_cols):  # noqa: ANN001, ANN202
    """The transpose in CSR (scipy's ``csr_tocsc``): each row's entries by ascending
    column of the original. With ``val`` None, the pattern only (no values returned)."""
    n = ptr.shape[0] - 1
    t_ptr = np.zeros(n_cols + 1, dtype=np.int32)
    for k in range(ptr[n]):
        t_ptr[idx[k] + 1] += 1
    for j in range(n_cols):
        t_ptr[j + 1] += t_ptr[j]
    fill = t_ptr[:-1].copy()
    t_idx = np.empty(ptr[n], dtype=np.int32)
    t_val = np.empty(ptr[n] if val is not None else 0)
    for i in range(n):
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            t_idx[fill[j]] = i
            if val is not None:
                t_val[fill[j]] = val[k]
            fill[j] += 1
    return t_ptr, t_idx, t_val


@njit(cache=True)
def _product_size(a_ptr, a_idx, b_ptr, b_idx, n_cols):  # noqa: ANN001, ANN202
    """The number of entries of the sparse product A B before exact zeros are dropped
    (distinct columns per row, summed over rows; scipy's ``csr_matmat_maxnnz``)."""
    n = a_ptr.shape[0] - 1
    last_row = np.full(n_cols, -1, dtype=np.int64)
    total = 0
    for i in range(n):
        for jj in range(a_ptr[i], a_ptr[i + 1]):
            j = a_idx[jj]
            for kk in range(b_ptr[j], b_ptr[j + 1]):
                k = b_idx[kk]
                total += last_row[k] != i
                last_row[k] = i
    return total


@njit(cache=True)
def _product(a_ptr, a_idx, a_val, b_ptr, b_idx, b_val, n_cols, size):  # noqa: ANN001, ANN202
    """The sparse product A B as scipy's ``csr_matmat`` computes it: row by row, the
    terms a_ij b_jk added into a dense accumulator in the order of A's row and B's rows,
    the row's columns then listed from the last first seen, exact zeros dropped.

    ``size`` is :func:`_product_size` (the outputs are allocated to it, as scipy does,
    not to a guessed size that would raise a large run's peak memory); where exact zeros
    were dropped, the outputs are views of shorter length."""
    n = a_ptr.shape[0] - 1
    after = np.full(n_cols, -1, dtype=np.int64)
    sums = np.zeros(n_cols)
    c_ptr = np.empty(n + 1, dtype=np.int32)
    c_idx = np.empty(size, dtype=np.int32)
    c_val = np.empty(size)
    c_ptr[0] = 0
    nnz = 0
    for i in range(n):
        head = -2
        length = 0
        for jj in range(a_ptr[i], a_ptr[i + 1]):
            j = a_idx[jj]
            v = a_val[jj]
            for kk in range(b_ptr[j], b_ptr[j + 1]):
                k = b_idx[kk]
                sums[k] += v * b_val[kk]
                old = after[k]  # k joins the row's list when first seen (no jump)
                first = old == -1
                after[k] = head if first else old
                head = k if first else head
                length += first
        for _ in range(length):
            value = sums[head]
            if value != 0.0:
                c_idx[nnz] = head
                c_val[nnz] = value
                nnz += 1
            previous = head
            head = after[head]
            after[previous] = -1
            sums[previous] = 0.0
        c_ptr[i + 1] = nnz
    return c_ptr, c_idx[:nnz], c_val[:nnz]


def _multiply(a: CSRArrays, b: CSRArrays) -> CSRArrays:
    """The sparse product A B by :func:`_product`, its size counted first (its rows'
    columns in scipy's order, not sorted); the integers are handed over unsigned (see
    :func:`mpsflow.rows.unsigned`)."""
    n_cols = b.shape[1]
    a_ptr, a_idx, b_ptr, b_idx = (unsigned(a.indptr), unsigned(a.indices), unsigned(b.indptr),
                                  unsigned(b.indices))
    product = _product(a_ptr, a_idx, a.data, b_ptr, b_idx, b.data, n_cols,
                       _product_size(a_ptr, a_idx, b_ptr, b_idx, n_cols))
    return CSRArrays(*product, n_cols, has_sorted_indices=False)


def _coarsen(a: CSRArrays) -> tuple[CSRArrays, CSRArrays] | None:
    """(P, R) of one Ruge-Stueben coarsening of ``a``, or None where the splitting makes
    every point coarse or every point fine (pyamg then stops)."""
    n = a.shape[0]
    c_ptr, c_idx, c_val, s_ptr, s_idx = _strength(unsigned(a.indptr), unsigned(a.indices),
                                                  a.data, THETA)
    t_ptr, t_idx, _ = _transpose(unsigned(s_ptr), unsigned(s_idx), None, n)
    splitting = np.empty(n, dtype=np.int32)
    amg_core.rs_cf_splitting(n, s_ptr, s_idx, t_ptr, t_idx, np.zeros(n, dtype=np.int32),
                             splitting)
    coarse = int(np.count_nonzero(splitting == _C_NODE))
    if coarse in (0, n):
        return None
    p_ptr = np.empty(n + 1, dtype=np.int32)
    amg_core.rs_direct_interpolation_pass1(n, c_ptr, c_idx, splitting, p_ptr)
    p_idx = np.empty(int(p_ptr[-1]), dtype=np.int32)
    p_val = np.empty(int(p_ptr[-1]))
    amg_core.rs_direct_interpolation_pass2(n, a.indptr, a.indices, a.data, c_ptr, c_idx,
                                           c_val, splitting, p_ptr, p_idx, p_val)
    r_ptr, r_idx, r_val = _transpose(unsigned(p_ptr), unsigned(p_idx), p_val, coarse)
    return (CSRArrays(p_ptr, p_idx, p_val, coarse, has_sorted_indices=False),
            CSRArrays(r_ptr, r_idx, r_val, n))  # R: a transpose, its rows sorted


def ruge_stuben_levels(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                       max_coarse: int = 200, max_levels: int = 30) -> list[Level]:
    """The levels of pyamg's Ruge-Stueben hierarchy of the square CSR matrix (``indptr``,
    ``indices``, ``data``) with direct interpolation, bit for bit (see the module's
    docstring): coarsened while a level has more than ``max_coarse`` rows and there are
    fewer than ``max_levels`` levels."""
    if int(indptr[-1]) > np.iinfo(np.int32).max:
        raise ValueError(f"PPE matrix with {int(indptr[-1])} entries: the AMG set-up takes "
                         f"at most {np.iinfo(np.int32).max} (32-bit indices, pyamg's kernels)")
    a = CSRArrays(np.ascontiguousarray(indptr, dtype=np.int32),
                  np.ascontiguousarray(indices, dtype=np.int32),
                  np.ascontiguousarray(data, dtype=np.float64), has_sorted_indices=False)
    levels: list[Level] = []
    while len(levels) + 1 < max_levels and a.shape[0] > max_coarse:
        step = _coarsen(a)
        if step is None:
            break
        p, r = step
        levels.append(Level(a, p, r))
        a = _multiply(_multiply(r, a), p)  # the Galerkin product A_{l+1} = (R_l A_l) P_l
    levels.append(Level(a, None, None))
    return levels
