"""Compiled, thread-parallel conjugate gradients preconditioned by an AMG V-cycle.

:mod:`~mpsflow.pressure.coarsening` builds pyamg's Ruge-Stueben hierarchy (the levels'
matrices A_l, interpolation P_l and restriction R_l = P_l^T; here, a dense
pseudo-inverse of the coarsest matrix); this module flattens it and runs the
preconditioned CG loop and its V-cycles with every matrix pass and vector update in
compiled, thread-parallel kernels (the loops over levels and iterations stay in
Python: a few dozen kernel calls per V-cycle).
The V-cycle reads every level's matrix values in single precision
(:data:`PRECONDITIONER_DTYPE`); CG itself works in double precision.

Results must not depend on the number of threads (issue 5), so nothing here
depends on how rows are shared out:

* the smoother is a *hybrid* Gauss-Seidel: rows are cut into fixed blocks of
  ``BLOCK`` consecutive rows (a property of the matrix, not of the thread
  count); inside a block the sweep is Gauss-Seidel, across blocks it reads the
  values from before the sweep (block Jacobi). One forward sweep pre-smooths
  and one backward sweep, its adjoint, post-smooths, so the V-cycle is a
  symmetric positive definite preconditioner and CG stays valid (one sweep
  each side, not pyamg's default symmetric pair: a few more CG iterations, each
  cheaper);
  for a diagonally dominant matrix such as the PPE the hybrid sweep converges
  (M + M^T - A = D - A_offblock is diagonally dominant);
* dot products add fixed blocks of ``BLOCK`` entries in parallel, then add the
  block sums in order.

With rows sorted along a space-filling curve (the particles are Morton-sorted) a
block is a compact patch of fluid and the hybrid sweep loses little against a
true Gauss-Seidel sweep.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields

import numba
import numpy as np
import scipy.sparse as sp
from numba import get_num_threads, prange

from ..compiled import FASTMATH, PARALLEL
from ..rows import unsigned
from ..stateful import StateError, entry
from .coarsening import ruge_stuben_levels
from .csr import CSRArrays

#: Rows per smoother block and entries per partial sum (fixed, so results do not
#: depend on the thread count).
BLOCK = 512

#: Precision of the matrix values the V-cycle reads (every level's A, P and R). The
#: V-cycle is the preconditioner: single-precision coefficients make it the cycle of a
#: matrix perturbed by 6e-8 relative, still symmetric positive definite, while CG's own
#: products and residuals stay in double precision, so the solution's accuracy does
#: not change. It reads a third fewer bytes per matrix entry.
PRECONDITIONER_DTYPE = np.float32

#: With more than one thread, coarse levels with at least this many rows run their
#: sweeps and products in thread-parallel kernels (one kernel call each, some 8
#: microseconds to start at two threads); smaller ones, and all of them on one thread,
#: run in the serial coarse cycle (on one thread the serial loops are the faster).
PARALLEL_LEVEL_ROWS = 4096


@dataclass(frozen=True)
class Hierarchy:
    """An AMG hierarchy flattened into arrays, level after level.

    This is the V-cycle's internal layout of the levels' matrices, not a second matrix
    type: the set-up builds each level as a :class:`~mpsflow.pressure.csr.CSRArrays`
    (:func:`~mpsflow.pressure.coarsening.ruge_stuben_levels`), and
    :func:`build_hierarchy` copies them into one set of arrays per kind (A, P, R) so that
    a whole V-cycle runs on a few arrays (and a checkpoint stores them as they are).
    Level l has ``sizes[l]`` rows starting at ``row_offset[l]`` of the stacked
    vectors. The matrices of the coarse levels l >= 1 are stacked CSR arrays
    (``a_ptr`` has one extra entry per level; level l's rows start at
    ``a_row[l - 1]``), likewise P_l (rows of level l, columns of level l+1) and
    R_l (rows of level l+1, columns of level l), l = 0 .. levels-2. ``a_inv_diag``
    and ``a_lower_end`` hold, row by row of the stacked coarse matrices, the inverse
    diagonal and where the row's strictly lower part ends (see :func:`_diagonal`). The
    finest level's matrix is not stored: a V-cycle smooths with the matrix being
    solved (see :func:`amg_cg`).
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
    a_inv_diag: np.ndarray
    a_lower_end: np.ndarray
    coarse_inverse: np.ndarray

    @property
    def levels(self) -> int:
        """Number of levels, the finest included."""
        return int(self.sizes.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The hierarchy's arrays by field name (not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> Hierarchy:
        """The hierarchy of :meth:`arrays` (e.g. read back from a checkpoint), checked
        (:func:`_checked_arrays`: the V-cycle's kernels index without bounds checks).
        ValueError names any missing field, :class:`~mpsflow.stateful.StateError` an
        array that is not what :func:`build_hierarchy` makes."""
        names = [f.name for f in fields(cls)]
        missing = [name for name in names if name not in arrays]
        if missing:
            raise ValueError(f"AMG hierarchy: missing arrays {', '.join(missing)}")
        checked = _checked_arrays(arrays)
        return cls(**{name: np.ascontiguousarray(checked[name]) for name in names})


def _checked_arrays(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays of a :class:`Hierarchy` with the dtypes, shapes and ranges
    :func:`build_hierarchy` gives them: level sizes >= 1 and their offsets, each stacked
    matrix's pointers rising within its entries and its columns within its level, finite
    values, a square coarsest inverse. Raises StateError naming the first that is not."""
    sizes = entry(arrays, "sizes", np.int64, (None,), low=1)
    if sizes.size == 0:
        raise StateError("sizes", "holds no level")
    out = {"sizes": sizes}
    offsets = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    out["row_offset"] = entry(arrays, "row_offset", np.int64, sizes.shape)
    if np.any(out["row_offset"] != offsets):
        raise StateError("row_offset", "does not hold the levels' first rows")
    n = [int(v) for v in sizes]
    shapes = {"a": [(n[k], n[k]) for k in range(1, len(n))],
              "p": [(n[k], n[k + 1]) for k in range(len(n) - 1)],
              "r": [(n[k + 1], n[k]) for k in range(len(n) - 1)]}
    for kind, matrices in shapes.items():
        ptr = entry(arrays, f"{kind}_ptr", np.uint64, (sum(r + 1 for r, _ in matrices) or 1,))
        idx = entry(arrays, f"{kind}_idx", np.uint32, (None,))
        val = entry(arrays, f"{kind}_val", PRECONDITIONER_DTYPE, idx.shape, finite=True)
        starts = entry(arrays, f"{kind}_row", np.int64, (max(len(matrices), 1),))
        slot = 0
        for k, (rows, columns) in enumerate(matrices):
            segment = ptr[slot:slot + rows + 1].astype(np.int64)
            if starts[k] != slot or np.any(np.diff(segment) < 0) or segment[-1] > idx.size:
                raise StateError(f"{kind}_ptr", "does not point into its entries row by row")
            if np.any(idx[segment[0]:segment[-1]] >= columns):
                raise StateError(f"{kind}_idx", f"holds a column beyond its level ({columns})")
            slot += rows + 1
        out.update({f"{kind}_ptr": ptr, f"{kind}_idx": idx, f"{kind}_val": val,
                    f"{kind}_row": starts})
    coarse_rows = (sum(n[1:]) or 1,)
    out["a_inv_diag"] = entry(arrays, "a_inv_diag", np.float64, coarse_rows, finite=True)
    out["a_lower_end"] = entry(arrays, "a_lower_end", np.uint64, coarse_rows,
                               high=out["a_idx"].size)
    out["coarse_inverse"] = entry(arrays, "coarse_inverse", np.float64, (n[-1], n[-1]),
                                  finite=True)
    return out


@numba.njit(cache=True)
def _stack_rows(ptr, idx, val, out_ptr, out_idx, out_val, slot, base):  # noqa: ANN001, ANN202
    """Copy a CSR matrix into the stacked arrays from pointer slot ``slot`` and entry
    ``base`` on: pointers offset by ``base``, each row's columns sorted (insertion sort:
    rows are short), values rounded to :data:`PRECONDITIONER_DTYPE`."""
    n = ptr.shape[0] - 1
    for i in range(n + 1):
        out_ptr[slot + i] = base + ptr[i]
    for i in range(n):
        lo = base + ptr[i]
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            v = PRECONDITIONER_DTYPE(val[k])
            pos = base + k
            while pos > lo and out_idx[pos - 1] > j:
                out_idx[pos] = out_idx[pos - 1]
                out_val[pos] = out_val[pos - 1]
                pos -= 1
            out_idx[pos] = j
            out_val[pos] = v


def _stack(matrices: list[CSRArrays]) -> tuple[np.ndarray, ...]:
    """Stack CSR matrices, columns sorted within rows: (indptr, indices, values, first
    indptr slot of each).

    Pointers and indices are unsigned (see :func:`mpsflow.rows.unsigned`), values
    single precision (see :data:`PRECONDITIONER_DTYPE`); the outputs are allocated once
    and filled (no temporary copies).
    """
    nnz = sum(int(m.indptr[-1]) for m in matrices)
    ptr = np.zeros(sum(m.shape[0] + 1 for m in matrices) or 1, dtype=np.uint64)
    idx = np.empty(nnz, dtype=np.uint32)
    val = np.empty(nnz, dtype=PRECONDITIONER_DTYPE)
    starts = np.zeros(max(len(matrices), 1), dtype=np.int64)
    base, slot = 0, 0
    for k, m in enumerate(matrices):
        starts[k] = slot
        _stack_rows(unsigned(m.indptr), unsigned(m.indices), m.data, ptr, idx, val, slot, base)
        base += int(m.indptr[-1])
        slot += m.shape[0] + 1
    return ptr, idx, val, starts


def build_hierarchy(matrix: sp.csr_matrix | CSRArrays, max_coarse: int = 200) -> Hierarchy:
    """Ruge-Stueben hierarchy of ``matrix`` (pyamg's classical AMG with direct
    interpolation, built by :func:`~mpsflow.pressure.coarsening.ruge_stuben_levels`),
    flattened. ``matrix`` is a scipy CSR matrix or the assembly's arrays."""
    levels = ruge_stuben_levels(matrix.indptr, matrix.indices, matrix.data, max_coarse)
    sizes = np.asarray([lv.A.shape[0] for lv in levels], dtype=np.int64)
    row_offset = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    a_ptr, a_idx, a_val, a_row = _stack([lv.A for lv in levels[1:]])
    p_ptr, p_idx, p_val, p_row = _stack([lv.P for lv in levels[:-1]])
    r_ptr, r_idx, r_val, r_row = _stack([lv.R for lv in levels[:-1]])
    diagonals = [_diagonal(a_ptr, a_idx, a_val, a_row[lev - 1], sizes[lev])
                 for lev in range(1, len(levels))]
    a_inv_diag = np.concatenate([d[0] for d in diagonals] or [np.zeros(1)])
    a_lower_end = np.concatenate([d[1] for d in diagonals] or [np.zeros(1, dtype=np.uint64)])
    # the coarsest level's dense pseudo-inverse, of its single-precision values like the
    # other levels' sweeps (the cycle is then the V-cycle of the rounded hierarchy)
    coarsest = levels[-1].A
    dense = sp.csr_matrix((coarsest.data.astype(PRECONDITIONER_DTYPE), coarsest.indices,
                           coarsest.indptr), shape=coarsest.shape).toarray()
    coarse_inverse = np.linalg.pinv(dense.astype(np.float64))
    return Hierarchy(sizes, row_offset, a_ptr, a_idx, a_val, a_row, p_ptr, p_idx, p_val,
                     p_row, r_ptr, r_idx, r_val, r_row, a_inv_diag, a_lower_end,
                     np.ascontiguousarray(coarse_inverse))


@numba.njit(cache=True, inline="always")
def _sum_in_order(partial: np.ndarray) -> float:
    """partial[0] + partial[1] + ..., left to right (the same order for any thread count)."""
    total = 0.0
    for blk in range(partial.shape[0]):
        total += partial[blk]
    return total


@numba.njit(parallel=PARALLEL, cache=True, fastmath=FASTMATH)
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
    return _sum_in_order(partial)


#: Modes of :func:`_spmv`.
_SET, _ADD, _RESIDUAL = 0, 1, 2


@numba.njit(cache=True, inline="always", fastmath=FASTMATH)
def _spmv_rows(ptr, idx, val, row0, x, b, out, mode, lo, hi):  # noqa: ANN001, ANN202
    """Rows lo..hi-1 of :func:`_spmv` (the serial core it and the coarse cycle share)."""
    for i in range(lo, hi):
        s = 0.0
        for k in range(ptr[row0 + i], ptr[row0 + i + 1]):
            s += val[k] * x[idx[k]]
        if mode == _SET:
            out[i] = s
        elif mode == _ADD:
            out[i] = b[i] + s
        else:
            out[i] = b[i] - s


@numba.njit(parallel=PARALLEL, cache=True, fastmath=FASTMATH)
def _spmv(ptr, idx, val, row0, x, b, out, mode):  # noqa: ANN001, ANN202
    """out = M x, out = b + M x or out = b - M x (``mode``) for the stacked CSR matrix M
    whose row pointers start at ptr[row0]; rows shared out in blocks of ``BLOCK``."""
    n = out.shape[0]
    for blk in prange((n + BLOCK - 1) // BLOCK):
        _spmv_rows(ptr, idx, val, row0, x, b, out, mode, blk * BLOCK, min(n, (blk + 1) * BLOCK))


@numba.njit(cache=True, inline="always")
def _inverse_diagonal(idx, val, i, k, end):  # noqa: ANN001, ANN202
    """1 / a_ii when entry k, the first of row i with j >= i (the row ends before
    ``end``), is its diagonal and not 0; else 0 (the sweeps then leave that row)."""
    return 1.0 / val[k] if k < end and idx[k] == i and val[k] != 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def _row_diagonal(ptr, idx, val, row0, i):  # noqa: ANN001, ANN202
    """For row i of the stacked CSR matrix whose row pointers start at ptr[row0]
    (columns sorted): :func:`_inverse_diagonal` and the position in ``idx`` of the row's
    first entry with j >= i (where its strictly lower part ends), found by counting the
    entries below it: no jump out of the loop (see :func:`_fine_arrays`)."""
    start, end = ptr[row0 + i], ptr[row0 + i + 1]
    below = np.uint64(0)
    for k in range(start, end):
        below += np.uint64(idx[k] < i)
    return _inverse_diagonal(idx, val, i, start + below, end), start + below


@numba.njit(cache=True)
def _diagonal(ptr, idx, val, row0, n):  # noqa: ANN001, ANN202
    """:func:`_row_diagonal` of rows 0..n-1: (inverse diagonal, lower-part ends).

    Serial: it runs on the coarse levels once per hierarchy build."""
    inv_diag = np.zeros(n)
    lower_end = np.empty(n, dtype=np.uint64)
    for i in range(n):
        inv_diag[i], lower_end[i] = _row_diagonal(ptr, idx, val, row0, i)
    return inv_diag, lower_end


@numba.njit(cache=True, parallel=PARALLEL)
def _fine_arrays(ptr, idx, val):  # noqa: ANN001, ANN202
    """The values of the matrix being solved in :data:`PRECONDITIONER_DTYPE`, and
    :func:`_row_diagonal` of each of its rows, in one pass parallel over rows: each
    row's values are copied and its entries below the diagonal counted in the same
    loop (no search that stops at the diagonal, which would jump out at a different
    place in every row)."""
    n = ptr.shape[0] - 1
    single = np.empty(val.shape[0], dtype=PRECONDITIONER_DTYPE)
    inv_diag = np.zeros(n)
    lower_end = np.empty(n, dtype=np.uint64)
    for i in prange(n):
        start, end = ptr[i], ptr[i + 1]
        row = np.uint32(i)
        below = np.uint64(0)
        for k in range(start, end):
            single[k] = val[k]
            below += np.uint64(idx[k] < row)
        lower_end[i] = start + below
        inv_diag[i] = _inverse_diagonal(idx, single, row, start + below, end)
    return single, inv_diag, lower_end


@numba.njit(cache=True, inline="always", fastmath=FASTMATH)
def _backward_block(ptr, idx, val, row0, inv_diag, b, x, x_old, lo, hi):  # noqa: ANN001, ANN202
    """The block lo..hi-1 of :func:`_backward_sweep` (the row sum in SIMD lanes): writes
    rows lo..hi-1 of x, reading x for the rows of the block it has written (i < j < hi)
    and ``x_old`` for every other row."""
    for i in range(hi - 1, lo - 1, -1):
        s = 0.0
        for k in range(ptr[row0 + i], ptr[row0 + i + 1]):
            j = idx[k]
            s += val[k] * (x[j] if i < j < hi else x_old[j])
        x[i] = x_old[i] + (b[i] - s) * inv_diag[i]


@numba.njit(parallel=PARALLEL, cache=True, fastmath=FASTMATH)
def _backward_sweep(ptr, idx, val, row0, inv_diag, b, x, x_old):  # noqa: ANN001, ANN202
    """One backward hybrid Gauss-Seidel sweep on A x = b from the iterate ``x_old``, written
    into x: Gauss-Seidel inside fixed row blocks, last row first, and Jacobi across them
    (the adjoint of :func:`_forward_sweep_from_zero`'s sweep).

    Row i's update is x_i = x_old_i + (b_i - sum_j a_ij x_j) / a_ii over its whole row,
    each x_j chosen without a jump (the new value for the rows of the block already
    swept, x_old for the others): in a flowing state the block's edge falls at
    unpredictable places in a row. The V-cycle's
    interpolation writes the iterate into ``x_old`` directly, so the sweep needs no copy
    of it (one parallel loop, and one pass over x, fewer).
    """
    n = b.shape[0]
    for blk in prange((n + BLOCK - 1) // BLOCK):
        _backward_block(ptr, idx, val, row0, inv_diag, b, x, x_old, blk * BLOCK,
                        min(n, (blk + 1) * BLOCK))


@numba.njit(cache=True, inline="always", fastmath=FASTMATH)
def _forward_block(ptr, idx, val, row0, inv_diag, lower_end, b, x, lo, hi):  # noqa: ANN001, ANN202
    """The block lo..hi-1 of :func:`_forward_sweep_from_zero`: each row's strictly lower
    part only (up to ``lower_end``; sorted columns: the rest multiplies zeros), its sum
    in SIMD lanes."""
    for i in range(lo, hi):
        s = 0.0
        for k in range(ptr[row0 + i], lower_end[i]):
            j = idx[k]
            s += val[k] * (x[j] if j >= lo else 0.0)
        x[i] = (b[i] - s) * inv_diag[i]


@numba.njit(parallel=PARALLEL, cache=True, fastmath=FASTMATH)
def _forward_sweep_from_zero(ptr, idx, val, row0, inv_diag, lower_end, b, x):  # noqa: ANN001, ANN202
    """One forward hybrid Gauss-Seidel sweep on A x = b from x = 0 (the pre-smoother).

    Gauss-Seidel inside fixed row blocks, first row first, Jacobi across them. From
    a zero guess only the already updated rows of the own block, lo <= j < i,
    contribute, so with sorted columns a row is read only up to its diagonal and no
    copy of x is needed: half the matrix traffic of a general sweep, with the same
    result (the terms skipped are products with zeros).
    """
    n = b.shape[0]
    for blk in prange((n + BLOCK - 1) // BLOCK):
        _forward_block(ptr, idx, val, row0, inv_diag, lower_end, b, x, blk * BLOCK,
                       min(n, (blk + 1) * BLOCK))


@numba.njit(cache=True, fastmath=FASTMATH)
def _coarse_cycle(a_ptr, a_idx, a_val, a_row, a_inv_diag, a_lower_end, p_ptr, p_idx, p_val,  # noqa: ANN001, ANN201
                  p_row, r_ptr, r_idx, r_val, r_row, sizes, offset, coarse_inverse, xs, bs, rs,
                  scratch, first):
    """Levels first .. L-1 (first >= 1) of the V-cycle in one serial call: from level
    first's right-hand side in ``bs`` to its correction in ``xs`` (stacked vectors; the
    hierarchy's arrays).

    The same block sweeps and products as the fine level (the shared row cores), run in
    order: the coarse levels are small (a quarter of the rows and less), and as separate
    parallel kernels called from Python they cost more in call and thread start-up
    overhead (some 20 calls of 10-20 microseconds per cycle) than their work.
    """
    levels = sizes.shape[0]
    base = sizes[0]  # a_inv_diag starts with level 1
    for lev in range(first, levels - 1):
        o, n = offset[lev], sizes[lev]
        row0, d0 = a_row[lev - 1], o - base
        b, x, r = bs[o:o + n], xs[o:o + n], rs[o:o + n]
        for lo in range(0, n, BLOCK):
            _forward_block(a_ptr, a_idx, a_val, row0, a_inv_diag[d0:d0 + n],
                           a_lower_end[d0:d0 + n], b, x, lo, min(n, lo + BLOCK))
        _spmv_rows(a_ptr, a_idx, a_val, row0, x, b, r, _RESIDUAL, 0, n)
        oc, nc = offset[lev + 1], sizes[lev + 1]
        _spmv_rows(r_ptr, r_idx, r_val, r_row[lev], r, r, bs[oc:oc + nc], _SET, 0, nc)
    oc, nc = offset[levels - 1], sizes[levels - 1]
    for i in range(nc):  # the coarsest level: its dense pseudo-inverse
        s = 0.0
        for k in range(nc):
            s += coarse_inverse[i, k] * bs[oc + k]
        xs[oc + i] = s
    for lev in range(levels - 2, first - 1, -1):
        o, n = offset[lev], sizes[lev]
        oc, nc = offset[lev + 1], sizes[lev + 1]
        row0, d0 = a_row[lev - 1], o - base
        b, x = bs[o:o + n], xs[o:o + n]
        # the interpolated iterate x + P x_c goes to scratch, the sweep's x_old
        _spmv_rows(p_ptr, p_idx, p_val, p_row[lev], xs[oc:oc + nc], x, scratch, _ADD, 0, n)
        for lo in range(0, n, BLOCK):
            _backward_block(a_ptr, a_idx, a_val, row0, a_inv_diag[d0:d0 + n], b, x, scratch,
                            lo, min(n, lo + BLOCK))


class _Workspace:
    """Vectors of every level (stacked) reused by the V-cycles of one solve.

    Left uninitialised: a cycle writes every entry it reads first (the zero-guess sweep
    writes x, the residual r, the restriction the next level's b), so nothing carries
    from one cycle to the next. Made for each solve, not kept with the hierarchy, so
    that they do not add to the peak memory of the next step's assembly."""

    def __init__(self, hierarchy: Hierarchy) -> None:
        total = int(hierarchy.sizes.sum())
        self.xs, self.bs, self.rs = np.empty(total), np.empty(total), np.empty(total)
        self.scratch = np.empty(int(hierarchy.sizes[0]))


def _fine(matrix: sp.csr_matrix) -> tuple[np.ndarray, ...]:
    """CSR arrays of ``matrix`` in the kernels' types (unsigned pointers and indices),
    column indices sorted within rows (the zero-guess sweep relies on it): pointers,
    indices, values, the values in :data:`PRECONDITIONER_DTYPE` for the V-cycle, the
    inverse diagonal and the ends of the rows' lower parts (:func:`_fine_arrays`)."""
    if not matrix.has_sorted_indices:
        matrix.sort_indices()
    ptr, idx = matrix.indptr.astype(np.uint64), unsigned(matrix.indices)
    return (ptr, idx, matrix.data, *_fine_arrays(ptr, idx, matrix.data))


def _level(h: Hierarchy, fine: tuple[np.ndarray, ...], lev: int) -> tuple:
    """The arrays the sweeps and products of level ``lev`` read: (pointers, indices,
    single-precision values, first pointer slot, inverse diagonal, lower-part ends);
    level 0 is the matrix being solved (``fine``, from :func:`_fine`)."""
    if lev == 0:
        ptr, idx, _, val, inv_diag, lower_end = fine
        return ptr, idx, val, 0, inv_diag, lower_end
    d0, n = int(h.row_offset[lev] - h.sizes[0]), int(h.sizes[lev])
    return (h.a_ptr, h.a_idx, h.a_val, int(h.a_row[lev - 1]), h.a_inv_diag[d0:d0 + n],
            h.a_lower_end[d0:d0 + n])


def _v_cycle(h: Hierarchy, fine: tuple[np.ndarray, ...], rhs: np.ndarray,
             out: np.ndarray, work: _Workspace, top: int | None = None) -> None:
    """out = one V-cycle applied to rhs (zero initial guess on every level).

    The finest level smooths with ``fine`` (the arrays of the matrix being solved,
    from :func:`_fine`), the coarse levels with the hierarchy's own matrices. Whatever the
    coarse matrices, the cycle stays symmetric positive definite: it is the
    smoother's part M^-T (M + M^T - A) M^-1 (positive definite for a convergent
    smoother) plus a coarse correction that is positive semi-definite whenever
    the coarse cycle is SPD.

    The finest level and every coarse level of at least :data:`PARALLEL_LEVEL_ROWS` rows
    run as thread-parallel kernels called from here; the smaller levels run in one serial
    compiled call (:func:`_coarse_cycle`). Both apply the same row blocks in the same
    order, so where the line falls does not change the result. Compiling the whole
    cycle would make numba recompile every parallel kernel at its call site (a longer
    cold start). ``top``, the number of levels run in parallel kernels, is
    :func:`_parallel_levels` unless the caller computed it once for many cycles.
    """
    xs, bs, rs, scratch = work.xs, work.bs, work.rs, work.scratch
    sizes, offset = h.sizes, h.row_offset
    if h.levels == 1:
        np.dot(h.coarse_inverse, rhs, out=out)
        return
    top = _parallel_levels(h) if top is None else top
    for lev in range(top):
        o, n, oc, nc = offset[lev], sizes[lev], offset[lev + 1], sizes[lev + 1]
        ptr, idx, val, row0, inv_diag, lower_end = _level(h, fine, lev)
        # the finest level's iterate is ``out`` itself (no copy at the end)
        (b, x), r = ((rhs, out) if lev == 0 else (bs[o:o + n], xs[o:o + n])), rs[o:o + n]
        _forward_sweep_from_zero(ptr, idx, val, row0, inv_diag, lower_end, b, x)
        _spmv(ptr, idx, val, row0, x, b, r, _RESIDUAL)
        _spmv(h.r_ptr, h.r_idx, h.r_val, int(h.r_row[lev]), r, r, bs[oc:oc + nc], _SET)
    _coarse_cycle(h.a_ptr, h.a_idx, h.a_val, h.a_row, h.a_inv_diag, h.a_lower_end, h.p_ptr,
                  h.p_idx, h.p_val, h.p_row, h.r_ptr, h.r_idx, h.r_val, h.r_row, sizes, offset,
                  h.coarse_inverse, xs, bs, rs, scratch, top)
    for lev in range(top - 1, -1, -1):
        o, n, oc, nc = offset[lev], sizes[lev], offset[lev + 1], sizes[lev + 1]
        ptr, idx, val, row0, inv_diag, _ = _level(h, fine, lev)
        b, x = (rhs, out) if lev == 0 else (bs[o:o + n], xs[o:o + n])
        # the interpolated iterate x + P x_c goes to scratch, the sweep's x_old
        _spmv(h.p_ptr, h.p_idx, h.p_val, int(h.p_row[lev]), xs[oc:oc + nc], x, scratch[:n],
              _ADD)
        _backward_sweep(ptr, idx, val, row0, inv_diag, b, x, scratch[:n])


def _parallel_levels(h: Hierarchy) -> int:
    """How many levels, from the finest, :func:`_v_cycle` runs as thread-parallel kernels:
    the finest always, with two threads or more also the next ones of at least
    :data:`PARALLEL_LEVEL_ROWS` rows (on one thread the serial loops win)."""
    top = 1
    if get_num_threads() > 1:
        while top < h.levels - 1 and h.sizes[top] >= PARALLEL_LEVEL_ROWS:
            top += 1
    return top


@numba.njit(parallel=PARALLEL, cache=True, fastmath=FASTMATH)
def _cg_update(alpha, d, q, x, r):  # noqa: ANN001, ANN202
    """x += alpha d, r -= alpha q; returns r.r (fixed-block sums, like :func:`_dot`)."""
    n = x.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    partial = np.zeros(nblocks)
    for blk in prange(nblocks):
        s = 0.0
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            x[i] += alpha * d[i]
            r[i] -= alpha * q[i]
            s += r[i] * r[i]
        partial[blk] = s
    return _sum_in_order(partial)


@numba.njit(parallel=PARALLEL, cache=True)
def _xpay(x, beta, y):  # noqa: ANN001, ANN202
    """y = x + beta y."""
    for i in prange(y.shape[0]):
        y[i] = x[i] + beta * y[i]


def amg_cg(matrix: sp.csr_matrix, rhs: np.ndarray, x0: np.ndarray | None,
           hierarchy: Hierarchy, rtol: float, max_iterations: int
           ) -> tuple[np.ndarray, int, bool, float]:
    """Solve ``matrix @ x = rhs`` by CG preconditioned with a V-cycle of ``hierarchy``.

    ``matrix`` is a scipy CSR matrix or anything with its ``indptr``, ``indices``,
    ``data`` and ``has_sorted_indices`` (the assembly's
    :class:`~mpsflow.pressure.csr.CSRArrays`). The hierarchy may come from an earlier
    matrix of the same size: its V-cycle, smoothing the current matrix on the finest
    level, is still SPD, and any SPD preconditioner keeps CG exact. Stops when the
    recursively updated residual falls to rtol ||rhs||, as scipy's cg does; a breakdown
    (d.Ad or r.z not positive: a residual zero to round-off, a NaN, a matrix not SPD)
    ends the iterations unconverged instead of dividing by zero. Returns (x,
    iterations, converged, ||rhs - matrix @ x||), the last recomputed from x (the true
    residual, not the recursive one).
    """
    n = rhs.shape[0]
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=np.float64)
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    fine = _fine(matrix)
    ptr, idx, val = fine[:3]
    work, top = _Workspace(hierarchy), _parallel_levels(hierarchy)
    r, z, q = np.empty(n), np.empty(n), np.empty(n)
    _spmv(ptr, idx, val, 0, x, rhs, r, _RESIDUAL)
    target = rtol * np.sqrt(_dot(rhs, rhs))
    iterations, converged = 0, np.sqrt(_dot(r, r)) <= target
    if not converged:
        _v_cycle(hierarchy, fine, r, z, work, top)
        d = z.copy()
        rz = _dot(r, z)
        while iterations < max_iterations:
            iterations += 1
            _spmv(ptr, idx, val, 0, d, d, q, _SET)
            dq = _dot(d, q)
            if not (dq > 0.0 and rz > 0.0):  # breakdown: r is 0 to round-off, NaN, A not SPD
                break  # unconverged: the caller's health check reports it
            alpha = rz / dq
            if np.sqrt(_cg_update(alpha, d, q, x, r)) <= target:
                converged = True
                break
            _v_cycle(hierarchy, fine, r, z, work, top)
            rz_new = _dot(r, z)
            _xpay(z, rz_new / rz, d)
            rz = rz_new
        _spmv(ptr, idx, val, 0, x, rhs, r, _RESIDUAL)  # the true residual
    return x, iterations, bool(converged), float(np.sqrt(_dot(r, r)))


def residual_norm(matrix: sp.spmatrix, rhs: np.ndarray, x: np.ndarray) -> float:
    """||rhs - matrix @ x|| by the compiled, thread-parallel kernels (fixed-block sums)."""
    matrix = matrix if matrix.format == "csr" else matrix.tocsr()
    r = np.empty(rhs.shape[0])
    _spmv(matrix.indptr.astype(np.uint64), unsigned(matrix.indices), matrix.data, 0,
          np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(rhs, dtype=np.float64),
          r, _RESIDUAL)
    return float(np.sqrt(_dot(r, r)))


def v_cycle_function(hierarchy: Hierarchy, matrix: sp.csr_matrix
                     ) -> Callable[[np.ndarray], np.ndarray]:
    """One V-cycle of ``hierarchy``, smoothing ``matrix`` on the finest level, as a
    function of the right-hand side (the preconditioner of BiCGSTAB). The matrix's
    kernel arrays (:func:`_fine`: its single-precision copy, its diagonals) and the
    workspace are made once, not at every application."""
    fine, work = _fine(matrix), _Workspace(hierarchy)

    def apply(rhs: np.ndarray) -> np.ndarray:
        out = np.empty(int(hierarchy.sizes[0]))
        _v_cycle(hierarchy, fine, np.ascontiguousarray(rhs, dtype=np.float64), out, work)
        return out

    return apply
