"""Incomplete Cholesky factorisation without fill, IC(0): the ICCG preconditioner.

ICCG (conjugate gradients preconditioned by an incomplete Cholesky factor) is the
PPE solver of many MPS codes. It is offered beside Jacobi and AMG so that users can
compare against it (issue 5: "solver choice benchmarked: CG + Jacobi / IC / AMG";
the comparison: docs/performance.md).

For the PPE matrix A (equations.md section 7: symmetric, non-positive
off-diagonals, diagonally dominant, so an M-matrix) the factor L is lower
triangular with the sparsity pattern of A's lower triangle and satisfies

    (L L^T)_ij = a_ij   for every (i, j) stored in A's lower triangle,

computed row by row (left-looking):

    l_ik = (a_ik - sum_{j < k} l_ij l_kj) / l_kk,   k < i,
    l_ii = sqrt(a_ii - sum_{j < i} l_ij^2),

the sums running over the columns that rows i and k of L share. For an M-matrix
every pivot a_ii - sum l_ij^2 is positive (Meijerink & van der Vorst 1977), so the
factor exists; a pivot that is not positive (a matrix that is not an M-matrix) is
replaced by a_ii, the usual safeguard, and counted.

Applying the preconditioner, z = (L L^T)^-1 r, is a forward substitution with L
and a backward one with L^T. Both are serial recurrences: ICCG runs on one thread
whatever numba's thread count, and its results do not depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..compiled import FASTMATH


@njit(cache=True)
def _lower_pattern(ptr, idx):  # noqa: ANN001, ANN202
    """Row pointers of the lower triangle of the CSR matrix (``ptr``, ``idx``), diagonal
    included."""
    n = ptr.shape[0] - 1
    l_ptr = np.empty(n + 1, dtype=np.int64)
    l_ptr[0] = 0
    for i in range(n):
        count = 0
        for k in range(ptr[i], ptr[i + 1]):
            count += idx[k] <= i
        l_ptr[i + 1] = l_ptr[i] + count
    return l_ptr


@njit(cache=True, fastmath=FASTMATH)
def _factor(ptr, idx, val):  # noqa: ANN001, ANN202
    """IC(0) of the symmetric CSR matrix (``ptr``, ``idx``, ``val``; sorted columns):
    L's pointers, columns and values (each row's diagonal last) and the number of
    non-positive pivots replaced by a_ii (see the module's docstring)."""
    n = ptr.shape[0] - 1
    l_ptr = _lower_pattern(ptr, idx)
    nnz = l_ptr[n]
    l_idx = np.empty(nnz, dtype=np.int32)
    l_val = np.empty(nnz + 1)
    l_val[nnz] = 0.0  # the slot a column absent from the current row points to
    # where column j sits in the current row i of L (nnz where the row has none): the
    # sums over shared columns then run without a test
    where = np.full(n, nnz, dtype=np.int64)
    replaced = 0
    for i in range(n):
        start = l_ptr[i]
        out = start
        diagonal = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            if j < i:
                l_idx[out] = j
                l_val[out] = val[k]
                where[j] = out
                out += 1
            elif j == i:
                diagonal = val[k]
        end = out  # off-diagonal entries of row i: start .. end - 1, columns ascending
        for s in range(start, end):
            k = l_idx[s]
            # l_ik -= l_ij l_kj summed over the columns j < k of row k (zero where row i
            # has no entry j)
            last = l_ptr[k + 1] - 1
            total = 0.0
            for t in range(l_ptr[k], last):
                total += l_val[where[l_idx[t]]] * l_val[t]
            l_val[s] = (l_val[s] - total) / l_val[last]
        pivot = diagonal
        for s in range(start, end):
            pivot -= l_val[s] * l_val[s]
            where[l_idx[s]] = nnz
        if not pivot > 0.0:
            pivot = diagonal
            replaced += 1
        l_idx[end] = i
        l_val[end] = np.sqrt(pivot)
    return l_ptr, l_idx, l_val[:nnz], replaced


@njit(cache=True)
def _solve(l_ptr, l_idx, l_val, r):  # noqa: ANN001, ANN202
    """(L L^T)^-1 r: forward substitution with L, then backward with L^T (L stored by
    rows, so the backward pass scatters each solved value into the rows above)."""
    n = r.shape[0]
    z = np.empty(n)
    for i in range(n):
        total = r[i]
        last = l_ptr[i + 1] - 1
        for s in range(l_ptr[i], last):
            total -= l_val[s] * z[l_idx[s]]
        z[i] = total / l_val[last]
    for i in range(n - 1, -1, -1):
        last = l_ptr[i + 1] - 1
        zi = z[i] / l_val[last]
        z[i] = zi
        for s in range(l_ptr[i], last):
            z[l_idx[s]] -= l_val[s] * zi
    return z


@dataclass(frozen=True)
class IncompleteCholesky:
    """The IC(0) factor L of a PPE matrix, L L^T ~ A (see the module's docstring)."""

    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    #: Pivots that were not positive and were replaced by the diagonal of A.
    replaced_pivots: int

    @classmethod
    def of(cls, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray
           ) -> IncompleteCholesky:
        """IC(0) of the symmetric CSR matrix (columns sorted in every row)."""
        # 32-bit column indices, as the assembly writes them (not copied then) and L keeps
        # them: at a million particles the factor holds some 9M entries
        if indptr.shape[0] - 1 > np.iinfo(np.int32).max:
            raise ValueError("IC(0): more rows than 32-bit column indices can number")
        l_ptr, l_idx, l_val, replaced = _factor(np.ascontiguousarray(indptr, dtype=np.int64),
                                                np.ascontiguousarray(indices, dtype=np.int32),
                                                np.ascontiguousarray(data, dtype=np.float64))
        return cls(l_ptr, l_idx, l_val, int(replaced))

    def solve(self, r: np.ndarray) -> np.ndarray:
        """z = (L L^T)^-1 r, the preconditioner applied to ``r``."""
        return _solve(self.indptr, self.indices, self.data,
                      np.ascontiguousarray(r, dtype=np.float64))
