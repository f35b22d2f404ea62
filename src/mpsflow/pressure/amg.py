"""Compiled, thread-parallel conjugate gradients preconditioned by an AMG V-cycle.

pyamg builds the Ruge-Stueben hierarchy (the levels' matrices A_l, interpolation
P_l and restriction R_l = P_l^T, a dense pseudo-inverse of the coarsest matrix);
this module runs the whole preconditioned CG loop, V-cycles included, in one numba
function, so no Python runs between iterations and every matrix pass is spread
over the threads.

Results must not depend on the number of threads (issue 5), so nothing here
depends on how rows are shared out:

* the smoother is a *hybrid* Gauss-Seidel: rows are cut into fixed blocks of
  ``BLOCK`` consecutive rows (a property of the matrix, not of the thread
  count); inside a block the sweep is Gauss-Seidel, across blocks it reads the
  values from before the sweep (block Jacobi). One forward sweep pre-smooths
  and one backward sweep, its adjoint, post-smooths, so the V-cycle is a
  symmetric positive definite preconditioner and CG stays valid (one sweep
  each side instead of pyamg's default symmetric pair: 4.7 CG iterations
  instead of 3.6 at 20k particles, but 10-15 % less solve time);
  for a diagonally dominant matrix such as the PPE the hybrid sweep converges
  (M + M^T - A = D - A_offblock is diagonally dominant);
* dot products add fixed blocks of ``BLOCK`` entries in parallel, then add the
  block sums in order.

With rows sorted along a space-filling curve (the particles are Morton-sorted) a
block is a compact patch of fluid and the hybrid sweep loses little against a
true Gauss-Seidel sweep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import pyamg
import scipy.sparse as sp
from numba import prange

from ..neighbors import unsigned

#: Rows per smoother block and entries per partial sum (fixed, so results do not
#: depend on the thread count).
BLOCK = 512


@dataclass(frozen=True)
class Hierarchy:
    """An AMG hierarchy flattened into arrays, level after level.

    Level l has ``sizes[l]`` rows starting at ``row_offset[l]`` of the stacked
    vectors; its matrix rows start at ``a_row[l]`` of ``a_ptr`` (a stacked CSR
    array with one extra entry per level), likewise P (rows of level l, columns
    of level l+1) and R (rows of level l+1, columns of level l).
    """

    sizes: np.ndarray
    row_offset: np.ndarray
    a_ptr: np.ndarray
    a_idx: np.ndarray
    a_val: np.ndarray
    a_row: np.ndarray
    p_ptr: np.ndarray
    p_idx: np.ndarray
    p_val: np.ndarray
    p_row: np.ndarray
    r_ptr: np.ndarray
    r_idx: np.ndarray
    r_val: np.ndarray
    r_row: np.ndarray
    coarse_inverse: np.ndarray

    @property
    def levels(self) -> int:
        """Number of levels, the finest included."""
        return int(self.sizes.shape[0])


def _stack(matrices: list[sp.csr_matrix]) -> tuple[np.ndarray, ...]:
    """Stack CSR matrices: (indptr, indices, data, first indptr slot of each).

    Pointers and indices are unsigned (see :func:`mpsflow.neighbors.unsigned`).
    """
    ptrs, idxs, vals, starts = [], [], [], []
    base, slot = 0, 0
    for m in matrices:
        m = sp.csr_matrix(m)
        m.sort_indices()
        starts.append(slot)
        ptrs.append(m.indptr.astype(np.uint64) + np.uint64(base))
        idxs.append(m.indices.astype(np.uint32))
        vals.append(m.data.astype(np.float64))
        base += m.nnz
        slot += m.shape[0] + 1
    if not matrices:
        return (np.zeros(1, np.uint64), np.zeros(0, np.uint32), np.zeros(0), np.zeros(1, np.int64))
    return (np.concatenate(ptrs), np.concatenate(idxs), np.concatenate(vals),
            np.asarray(starts, dtype=np.int64))


def build_hierarchy(matrix: sp.csr_matrix, max_coarse: int = 200) -> Hierarchy:
    """Ruge-Stueben hierarchy of ``matrix`` (pyamg's classical AMG), flattened."""
    ml = pyamg.ruge_stuben_solver(sp.csr_matrix(matrix), max_coarse=max_coarse)
    levels = ml.levels
    sizes = np.asarray([lv.A.shape[0] for lv in levels], dtype=np.int64)
    row_offset = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    a_ptr, a_idx, a_val, a_row = _stack([lv.A for lv in levels])
    p_ptr, p_idx, p_val, p_row = _stack([lv.P for lv in levels[:-1]])
    r_ptr, r_idx, r_val, r_row = _stack([lv.R for lv in levels[:-1]])
    coarse_inverse = np.linalg.pinv(levels[-1].A.toarray())
    return Hierarchy(sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val,
                     p_row, r_ptr, r_idx, r_val, r_row, np.ascontiguousarray(coarse_inverse))


@numba.njit(parallel=True, cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum(a * b), added in fixed blocks so the result is independent of the threads."""
    n = a.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    partial = np.zeros(nblocks)
    for blk in prange(nblocks):
        s = 0.0
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            s += a[i] * b[i]
        partial[blk] = s
    total = 0.0
    for blk in range(nblocks):
        total += partial[blk]
    return total


@numba.njit(parallel=True, cache=True)
def _residual(ptr, idx, val, row0, x, b, out):  # noqa: ANN001, ANN202
    """out = b - A x for the CSR matrix whose row pointers start at ptr[row0]."""
    n = b.shape[0]
    for i in prange(n):
        s = b[i]
        for k in range(ptr[row0 + i], ptr[row0 + i + 1]):
            s -= val[k] * x[idx[k]]
        out[i] = s


@numba.njit(parallel=True, cache=True)
def _matvec(ptr, idx, val, row0, x, out, accumulate):  # noqa: ANN001, ANN202
    """out = M x (or out += M x) for the stacked CSR matrix M starting at ptr[row0]."""
    n = out.shape[0]
    for i in prange(n):
        s = 0.0
        for k in range(ptr[row0 + i], ptr[row0 + i + 1]):
            s += val[k] * x[idx[k]]
        if accumulate:
            out[i] += s
        else:
            out[i] = s


@numba.njit(parallel=True, cache=True)
def _hybrid_sweep(ptr, idx, val, row0, b, x, x_old, forward):  # noqa: ANN001, ANN202
    """One hybrid Gauss-Seidel sweep on A x = b (Gauss-Seidel inside fixed row blocks,
    Jacobi across them, reading ``x_old``, a copy of x from before the sweep)."""
    n = b.shape[0]
    for i in prange(n):
        x_old[i] = x[i]
    nblocks = (n + BLOCK - 1) // BLOCK
    for blk in prange(nblocks):
        lo = blk * BLOCK
        hi = min(n, lo + BLOCK)
        for step in range(hi - lo):
            i = lo + step if forward else hi - 1 - step
            s = b[i]
            diag = 0.0
            for k in range(ptr[row0 + i], ptr[row0 + i + 1]):
                j = idx[k]
                if j == i:
                    diag = val[k]
                elif lo <= j < hi:
                    s -= val[k] * x[j]
                else:
                    s -= val[k] * x_old[j]
            if diag != 0.0:
                x[i] = s / diag


@numba.njit(cache=True)
def _v_cycle(sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val, p_row,  # noqa: ANN001, ANN202
             r_ptr, r_idx, r_val, r_row, coarse_inverse, rhs, out, xs, bs, rs, scratch):
    """out = V-cycle applied to rhs (zero initial guess on every level)."""
    levels = sizes.shape[0]
    bs[: sizes[0]] = rhs
    for lev in range(levels - 1):
        o, n = row_offset[lev], sizes[lev]
        b, x, r = bs[o:o + n], xs[o:o + n], rs[o:o + n]
        x[:] = 0.0
        _hybrid_sweep(a_ptr, a_idx, a_val, a_row[lev], b, x, scratch[:n], True)
        _residual(a_ptr, a_idx, a_val, a_row[lev], x, b, r)
        oc, nc = row_offset[lev + 1], sizes[lev + 1]
        _matvec(r_ptr, r_idx, r_val, r_row[lev], r, bs[oc:oc + nc], False)
    oc, nc = row_offset[levels - 1], sizes[levels - 1]
    xc, bc = xs[oc:oc + nc], bs[oc:oc + nc]
    for i in range(nc):
        s = 0.0
        for j in range(nc):
            s += coarse_inverse[i, j] * bc[j]
        xc[i] = s
    for lev in range(levels - 2, -1, -1):
        o, n = row_offset[lev], sizes[lev]
        oc, nc = row_offset[lev + 1], sizes[lev + 1]
        b, x = bs[o:o + n], xs[o:o + n]
        _matvec(p_ptr, p_idx, p_val, p_row[lev], xs[oc:oc + nc], x, True)
        _hybrid_sweep(a_ptr, a_idx, a_val, a_row[lev], b, x, scratch[:n], False)
    out[:] = xs[: sizes[0]]


@numba.njit(parallel=True, cache=True)
def _axpy(alpha, x, y):  # noqa: ANN001, ANN202
    """y += alpha x."""
    for i in prange(y.shape[0]):
        y[i] += alpha * x[i]


@numba.njit(parallel=True, cache=True)
def _xpay(x, beta, y):  # noqa: ANN001, ANN202
    """y = x + beta y."""
    for i in prange(y.shape[0]):
        y[i] = x[i] + beta * y[i]


@numba.njit(cache=True)
def _pcg(ptr, idx, val, rhs, x, rtol, max_iterations,  # noqa: ANN001, ANN202
         sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val, p_row,
         r_ptr, r_idx, r_val, r_row, coarse_inverse):
    """Preconditioned CG on A x = rhs from the initial x (updated in place).

    Stops when the recursively updated residual falls to rtol ||rhs||, as scipy's
    cg does. Returns the iteration count and whether it converged.
    """
    n = rhs.shape[0]
    total = int(sizes.sum())
    xs, bs, rs = np.zeros(total), np.zeros(total), np.zeros(total)
    scratch = np.zeros(n)
    r = np.empty(n)
    z = np.empty(n)
    q = np.empty(n)
    _residual(ptr, idx, val, 0, x, rhs, r)
    target = rtol * np.sqrt(_dot(rhs, rhs))
    if np.sqrt(_dot(r, r)) <= target:
        return 0, True
    _v_cycle(sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val, p_row,
             r_ptr, r_idx, r_val, r_row, coarse_inverse, r, z, xs, bs, rs, scratch)
    d = z.copy()
    rz = _dot(r, z)
    for it in range(1, max_iterations + 1):
        _matvec(ptr, idx, val, 0, d, q, False)
        alpha = rz / _dot(d, q)
        _axpy(alpha, d, x)
        _axpy(-alpha, q, r)
        if np.sqrt(_dot(r, r)) <= target:
            return it, True
        _v_cycle(sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val, p_row,
                 r_ptr, r_idx, r_val, r_row, coarse_inverse, r, z, xs, bs, rs, scratch)
        rz_new = _dot(r, z)
        _xpay(z, rz_new / rz, d)
        rz = rz_new
    return max_iterations, False


def amg_cg(matrix: sp.csr_matrix, rhs: np.ndarray, x0: np.ndarray | None,
           hierarchy: Hierarchy, rtol: float, max_iterations: int) -> tuple[np.ndarray, int, bool]:
    """Solve ``matrix @ x = rhs`` by CG preconditioned with a V-cycle of ``hierarchy``.

    The hierarchy may come from an earlier matrix of the same size (any SPD
    preconditioner keeps CG exact). Returns (x, iterations, converged).
    """
    x = np.zeros(rhs.shape[0]) if x0 is None else np.array(x0, dtype=np.float64)
    h = hierarchy
    iterations, converged = _pcg(
        unsigned(matrix.indptr), unsigned(matrix.indices), matrix.data,
        np.ascontiguousarray(rhs, dtype=np.float64), x, float(rtol), int(max_iterations),
        h.sizes, h.row_offset, h.a_ptr, h.a_idx, h.a_val, h.a_row, h.p_ptr, h.p_idx,
        h.p_val, h.p_row, h.r_ptr, h.r_idx, h.r_val, h.r_row, h.coarse_inverse)
    return x, int(iterations), bool(converged)


def apply_v_cycle(hierarchy: Hierarchy, rhs: np.ndarray) -> np.ndarray:
    """One V-cycle of ``hierarchy`` applied to ``rhs`` (the preconditioner, for tests)."""
    h = hierarchy
    total = int(h.sizes.sum())
    out = np.empty(int(h.sizes[0]))
    _v_cycle(h.sizes, h.row_offset, h.a_ptr, h.a_idx, h.a_val, h.a_row, h.p_ptr, h.p_idx,
             h.p_val, h.p_row, h.r_ptr, h.r_idx, h.r_val, h.r_row, h.coarse_inverse,
             np.ascontiguousarray(rhs, dtype=np.float64), out, np.zeros(total),
             np.zeros(total), np.zeros(total), np.zeros(int(h.sizes[0])))
    return out
