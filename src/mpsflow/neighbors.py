"""Cell-linked-list neighbour search (equations.md section 8, step 1).

One search serves every operator: the list holds all pairs closer than
``radius + skin`` at the positions it was built from, and each operator
recomputes the current distance and applies its own radius. The skin makes
the list a Verlet list: it stays valid until some particle has moved more
than ``skin / 2`` since the build, which :meth:`NeighborList.update` checks.
Operators with a shorter reach use a sub-list filtered from it at the same
build (e.g. 2.6 l0 + skin for the SPH operators against 4.0 l0 + skin for the
MPS viscosity): about half the pairs to visit, and still valid as long as the
full list is.

The search is O(N): particles are binned into cubic cells of edge
``radius + skin`` by a counting sort, and the particles of a cell scan the
candidates of the 3^d cells around it, gathered and sorted once for the cell.
Both passes (counting, then filling the rows) are numba-parallel over cells.

Invariants: every row is sorted by neighbour index and never holds i itself; j is in
row i exactly when i is in row j; the search and every filter compute a pair's squared
distance the same way, bit for bit (no kernel here is compiled with fastmath); and the
lists do not depend on the thread count.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from .compiled import PARALLEL
from .rows import squared_distance, squared_distance_rows, unsigned
from .stateful import entry


class NonFinitePositionError(ValueError):
    """Positions given to the neighbour search hold NaN or inf; ``indices`` lists the rows."""

    def __init__(self, message: str, indices: np.ndarray) -> None:
        super().__init__(message)
        self.indices = indices


@njit(cache=True)
def _bin_particles(position, lower, cell_size, shape):
    """Counting sort of particles into cells; returns (cell_of, cell_start, cell_particles)."""
    n, d = position.shape
    ncell = 1
    for k in range(d):
        ncell *= shape[k]
    cell_of = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = 0
        stride = 1
        for k in range(d):
            ck = int((position[i, k] - lower[k]) / cell_size)
            ck = min(max(ck, 0), shape[k] - 1)
            c += ck * stride
            stride *= shape[k]
        cell_of[i] = c
    counts = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        counts[cell_of[i] + 1] += 1
    for c in range(ncell):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    cell_particles = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell_of[i]
        cell_particles[fill[c]] = i
        fill[c] += 1
    return cell_of, counts, cell_particles


@njit(cache=True, inline="always")
def _insertion_sort(a, lo, hi):
    """Sort a[lo:hi] in place. A cell's candidates are the concatenation of a few
    sorted cell lists, so few elements move far; numba's quicksort would add its own
    compilation to the cold start (and a Shell sort was slower on these lists)."""
    for p in range(lo + 1, hi):
        v = a[p]
        q = p
        while q > lo and a[q - 1] > v:
            a[q] = a[q - 1]
            q -= 1
        a[q] = v


@njit(cache=True, inline="always")
def _keep(sub_indices, q, end, j, inside):
    """Write j at cursor q of a row ending at ``end``; the cursor advances if ``inside``
    (q and end unsigned, see :func:`_fill_within`)."""
    if q < end:
        sub_indices[q] = j
        q += np.uint64(inside)
    return q


@njit(cache=True, inline="always")
def _neighbour_cells(c, shape, offsets, cell_start, cell_particles, cells):
    """Write to ``cells`` the non-empty cells at the 3^d offsets from cell c (those on
    the grid), ordered by their first particle; return how many there are.

    A cell's particles are listed in increasing index (the binning is a stable
    counting sort), so once the particles are sorted along the Z-curve of these cells
    (:meth:`NeighborList.search_order`) every cell holds a contiguous index range and
    the candidates come in increasing order: they need no sorting, and little as the
    particles drift from that order between sorts.
    """
    count = 0
    for o in range(offsets.shape[0]):
        nc = 0
        stride = 1
        rest = np.int64(c)  # c may be a parallel loop index (unsigned)
        off_grid = False
        for k in range(shape.shape[0]):
            ck = rest % shape[k] + offsets[o, k]
            rest //= shape[k]
            off_grid = off_grid or ck < 0 or ck >= shape[k]
            nc += ck * stride
            stride *= shape[k]
        if off_grid or cell_start[nc] == cell_start[nc + 1]:
            continue
        first = cell_particles[cell_start[nc]]
        q = count
        while q > 0 and cell_particles[cell_start[cells[q - 1]]] > first:
            cells[q] = cells[q - 1]
            q -= 1
        cells[q] = nc
        count += 1
    return count


@njit(cache=True, inline="always")
def _cell_candidates(c, shape, offsets, cell_start, cell_particles, position, cells, cand,
                     cand_position):
    """Gather the particles of the 3^d cells around cell c, sorted by index, into
    cand[:m] and their coordinates into cand_position[:, :m]; return m.

    Every particle of cell c has these candidates: sorted once for the cell, they give
    sorted rows with no sort per row, and their coordinates, contiguous, let the
    distance loop run in SIMD lanes instead of gathering each candidate's position.
    The cells' concatenation is nearly sorted (see :func:`_neighbour_cells`), so the
    insertion sort has little to do.
    """
    ncells = _neighbour_cells(c, shape, offsets, cell_start, cell_particles, cells)
    m = 0
    for t in range(ncells):
        for s in range(cell_start[cells[t]], cell_start[cells[t] + 1]):
            cand[m] = cell_particles[s]
            m += 1
    _insertion_sort(cand, 0, m)
    for q in range(m):
        for k in range(position.shape[1]):
            cand_position[k, q] = position[cand[q], k]
    return m


@njit(cache=True, inline="always")
def _candidate_inside(cand, cand_position, q, position, i, r2max):
    """1 if candidate q (of :func:`_cell_candidates`) lies closer than sqrt(r2max) to
    particle i and is not i itself, else 0; the distance is that of
    :func:`squared_distance`, bit for bit.

    The two tests are combined with ``&``, not ``and``: Python's ``and`` is a jump, which
    the compiler kept in the filling pass's flag loop, where a third of the candidates
    lie inside at unpredictable places."""
    d = position.shape[1]
    dx = cand_position[0, q] - position[i, 0]
    dy = cand_position[1, q] - position[i, 1] if d > 1 else 0.0
    dz = cand_position[2, q] - position[i, 2] if d > 2 else 0.0
    return (dx * dx + dy * dy + dz * dz < r2max) & (cand[q] != i)


@njit(cache=True, parallel=PARALLEL)
def _search_cells(position, shape, offsets, cell_start, cell_particles, occupied, r2max,
                  most, indptr, indices):
    """The pair search, cell by cell over the ``occupied`` cells; ``most`` bounds the
    candidates of any cell.

    With an empty ``indices`` it returns each particle's number of pairs. Otherwise it
    writes row i to indices[indptr[i]:indptr[i + 1]] (and returns zeros): the
    candidates' flags first, in SIMD lanes, then the candidates packed into a row
    buffer at a cursor that advances by the flag, with no jump (about a third of the
    candidates lie inside, at unpredictable places once the particles are
    disordered), then the row copied out. The parallel loop runs over occupied cells
    only: over all cells, the thread that got the air above the water had nearly
    nothing to do. The scratch arrays are allocated once per thread's share of the
    loop: numba hoists them into the start of the outlined loop body (its parallel
    diagnostics list them under "Allocation hoisting").
    """
    n, d = position.shape
    counts = np.zeros(n, dtype=np.int64)
    fill = indices.shape[0] > 0
    for k in prange(occupied.shape[0]):
        cells = np.empty(offsets.shape[0], dtype=np.int64)
        cand = np.empty(most, dtype=np.int64)
        cand_position = np.empty((d, most))
        inside = np.empty(most, dtype=np.uint8)
        row = np.empty(most, dtype=np.int64)
        c = occupied[k]
        m = _cell_candidates(c, shape, offsets, cell_start, cell_particles, position, cells,
                             cand, cand_position)
        for s in range(cell_start[c], cell_start[c + 1]):
            i = cell_particles[s]
            if fill:
                for q in range(m):
                    inside[q] = _candidate_inside(cand, cand_position, q, position, i,
                                                  r2max)
                count = 0
                for q in range(m):
                    row[count] = cand[q]
                    count += inside[q]
                start = indptr[i]
                for q in range(min(count, indptr[i + 1] - start)):
                    indices[start + q] = row[q]
            else:
                count = 0
                for q in range(m):
                    count += _candidate_inside(cand, cand_position, q, position, i, r2max)
                counts[i] = count
    return counts


@njit(cache=True, parallel=PARALLEL)
def _count_within(position, indptr, indices, r2max, inside):
    """counts[i, m] = number of j in row i with r_ij^2 < r2max[m], m < 3 (compare, no jump);
    ``inside[p]`` gets pair p's bits (bit m: within radius m) for :func:`_fill_within`.

    The flags are bytes and the counters unsigned, so the loop stays in narrow integer
    types (not booleans summed into signed counters)."""
    n = position.shape[0]
    k = r2max.shape[0]
    counts = np.zeros((n, k), dtype=np.int64)
    r0 = r2max[0]
    r1 = r2max[1] if k > 1 else 0.0
    r2_ = r2max[2] if k > 2 else 0.0
    for i in prange(n):
        c0 = np.uint64(0)
        c1 = np.uint64(0)
        c2 = np.uint64(0)
        for p in range(indptr[i], indptr[i + 1]):
            r2 = squared_distance(position, i, indices[p])
            b0 = np.uint8(1) if r2 < r0 else np.uint8(0)
            b1 = np.uint8(1) if r2 < r1 else np.uint8(0)
            b2 = np.uint8(1) if r2 < r2_ else np.uint8(0)
            c0 += b0
            c1 += b1
            c2 += b2
            inside[p] = b0 | (b1 << np.uint8(1)) | (b2 << np.uint8(2))
        counts[i, 0] = c0
        if k > 1:
            counts[i, 1] = c1
        if k > 2:
            counts[i, 2] = c2
    return counts


@njit(cache=True)
def _sub_pointers(counts):
    """Row pointers of each radius's list, from the row counts of :func:`_count_within`:
    sub_ptr[m] for radius m (each list's own pointers, from 0) and where each list starts
    in the shared index buffer (``start[m]``; ``start[k]`` is the buffer's length),
    in one compiled call (numpy's strided cumulative sums were the slower glue)."""
    n, k = counts.shape
    sub_ptr = np.empty((k, n + 1), dtype=np.int64)
    start = np.empty(k + 1, dtype=np.int64)
    start[0] = 0
    for m in range(k):
        total = 0
        sub_ptr[m, 0] = 0
        for i in range(n):
            total += counts[i, m]
            sub_ptr[m, i + 1] = total
        start[m + 1] = start[m] + total
    return sub_ptr, start


@njit(cache=True, parallel=PARALLEL)
def _fill_within(indptr, indices, inside, sub_ptr, start, sub_indices):
    """Write row i's pairs within radius m (bit m of ``inside``, from :func:`_count_within`)
    to sub_indices[start[m] + sub_ptr[m, i] : start[m] + sub_ptr[m, i+1]]: no distance is
    computed again.

    Each candidate is written at the row's cursor and the cursor advances only when the
    pair is inside (a compare instead of a jump: the particles' disorder makes the
    cut-off unpredictable); a full row takes no more writes, so a row never spills.
    At most 3 radii (scalar cursors).
    """
    n = indptr.shape[0] - 1
    k = sub_ptr.shape[0]
    zero = np.uint64(0)
    for i in prange(n):
        # unsigned cursors: numba checks every signed index for a negative, wrap-around
        # value
        q0, e0 = np.uint64(start[0] + sub_ptr[0, i]), np.uint64(start[0] + sub_ptr[0, i + 1])
        q1, e1 = ((np.uint64(start[1] + sub_ptr[1, i]), np.uint64(start[1] + sub_ptr[1, i + 1]))
                  if k > 1 else (zero, zero))
        q2, e2 = ((np.uint64(start[2] + sub_ptr[2, i]), np.uint64(start[2] + sub_ptr[2, i + 1]))
                  if k > 2 else (zero, zero))
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            bits = inside[p]
            q0 = _keep(sub_indices, q0, e0, j, bits & 1)
            q1 = _keep(sub_indices, q1, e1, j, (bits >> 1) & 1)
            q2 = _keep(sub_indices, q2, e2, j, (bits >> 2) & 1)


def filter_pairs_multi(position: np.ndarray, indptr: np.ndarray, indices: np.ndarray,
                       radii: tuple[float, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each radius, the pairs of the CSR list ``(indptr, indices)`` with r_ij < radius.

    One counting pass computes each distance once and keeps, per pair, a byte of
    which radii it lies within; the filling pass reads those bytes instead of the
    positions. Rows stay sorted; pointers and indices are unsigned like
    :func:`find_pairs`. The lists share one index buffer. At most 3 radii.
    """
    if not 1 <= len(radii) <= 3:
        raise ValueError(f"filter_pairs_multi: 1 to 3 radii, got {len(radii)}")
    r2max = np.asarray(radii, dtype=np.float64) ** 2
    inside = np.empty(indices.shape[0], dtype=np.uint8)  # 1 byte per pair, for one step
    counts = _count_within(position, indptr, indices, r2max, inside)
    sub_ptr, start = _sub_pointers(counts)
    sub_indices = np.empty(start[-1], dtype=indices.dtype)
    _fill_within(indptr, indices, inside, sub_ptr, start, sub_indices)
    return [(unsigned(sub_ptr[m]), unsigned(sub_indices[start[m]:start[m + 1]]))
            for m in range(r2max.shape[0])]


def _cell_offsets(dim: int) -> np.ndarray:
    """All 3^d offsets in {-1, 0, 1}^d."""
    grids = np.meshgrid(*([np.array([-1, 0, 1])] * dim), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1).astype(np.int64)


#: Most cells per particle of the cell grid; coarser cells are used beyond it.
MAX_CELLS_PER_PARTICLE: int = 8


def _grid(position: np.ndarray, radius: float, bounds: tuple[np.ndarray, np.ndarray] | None
          ) -> tuple[np.ndarray, float, np.ndarray]:
    """Lower corner, cell edge and cell counts of the search grid.

    The grid spans ``bounds`` (or the particles' bounding box); particles outside
    it fall into the boundary cells, which keeps the search exact (only slower
    for those particles). The cell edge is at least ``radius`` and grows so that
    the grid never has more than MAX_CELLS_PER_PARTICLE cells per particle: one
    stray particle far away cannot make the grid huge.
    """
    n, dim = position.shape
    if bounds is None:
        lower, upper = position.min(axis=0), position.max(axis=0)
    else:
        lower = np.maximum(np.asarray(bounds[0], float), position.min(axis=0))
        upper = np.minimum(np.asarray(bounds[1], float), position.max(axis=0))
        upper = np.maximum(upper, lower)
    extent = upper - lower
    cell = radius
    budget = MAX_CELLS_PER_PARTICLE * n + 64
    while np.prod(np.floor(extent / cell) + 1.0) > budget:
        cell *= 1.5
    shape = (np.floor(extent / cell) + 1.0).astype(np.int64)
    return lower, float(cell), shape


def find_pairs(position: np.ndarray, radius: float,
               bounds: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Return the CSR neighbour list (indptr, indices) of all pairs i != j with r_ij < radius.

    Rows are sorted by neighbour index; ``indptr`` (uint64) has N + 1 entries and
    ``indices`` are uint32 (see :func:`unsigned`). ``bounds`` (lower, upper)
    optionally limits the cell grid to the region where the particles are expected
    (the simulation domain). Raises ValueError for non-finite positions.
    """
    if radius <= 0.0:
        raise ValueError(f"neighbour radius must be positive, got {radius}")
    position = np.ascontiguousarray(position, dtype=np.float64)
    n, dim = position.shape
    if n == 0:
        return np.zeros(1, dtype=np.uint64), np.zeros(0, dtype=np.uint32)
    if not np.isfinite(position).all():
        bad = np.flatnonzero(~np.isfinite(position).all(axis=1))
        raise NonFinitePositionError(
            f"non-finite positions of {bad.size} particles (first index {bad[0]})", bad)
    lower, cell, shape = _grid(position, radius, bounds)
    _, cell_start, cell_particles = _bin_particles(position, lower, cell, shape)
    offsets = _cell_offsets(dim)
    r2max = radius * radius
    occupied = np.flatnonzero(cell_start[1:] != cell_start[:-1])
    occupancy = np.diff(cell_start)
    most = int(occupancy.max()) * offsets.shape[0]
    args = (position, shape, offsets, cell_start, cell_particles, occupied, r2max, most)
    counts = _search_cells(*args, np.zeros(1, dtype=np.int64), np.empty(0, dtype=np.int32))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(indptr[-1], dtype=np.int32)  # 4 bytes per pair (N < 2^31)
    _search_cells(*args, indptr, indices)
    return unsigned(indptr), unsigned(indices)


def morton_order(position: np.ndarray, cell: float, lower: np.ndarray | None = None
                 ) -> np.ndarray:
    """Permutation that sorts particles along a Z-order (Morton) curve of cells of edge ``cell``
    whose grid starts at ``lower`` (default: the particles' lower corner; particles below
    it fall into the first cells).

    Sorting particles this way keeps neighbours close in memory, which makes
    every neighbour loop cache-friendly.
    """
    lower = position.min(axis=0) if lower is None else lower
    coords = np.maximum(np.floor((position - lower) / cell), 0.0).astype(np.uint64)
    code = np.zeros(position.shape[0], dtype=np.uint64)
    dim = position.shape[1]
    bits = 21 if dim == 3 else 31
    for b in range(bits):
        for k in range(dim):
            bit = (coords[:, k] >> np.uint64(b)) & np.uint64(1)
            code |= bit << np.uint64(b * dim + k)
    return np.argsort(code, kind="stable")


@njit(cache=True, parallel=PARALLEL)
def _max_displacement2(position, reference):
    """max_i |position_i - reference_i|^2 (0 for no particles; NaN if any is NaN)."""
    n = position.shape[0]
    d2 = np.zeros(n)
    for i in prange(n):
        d2[i] = squared_distance_rows(reference, i, position, i)
    best = 0.0
    for i in range(n):
        if d2[i] != d2[i]:
            return d2[i]  # NaN: the list is invalid for these positions
        if d2[i] > best:
            best = d2[i]
    return best


@dataclass
class NeighborList:
    """A Verlet neighbour list: all pairs closer than ``radius + skin`` at ``reference``.

    Valid for any positions where no particle has moved more than
    ``skin / 2`` from ``reference``; :meth:`update` rebuilds when that fails.
    ``sub_radii`` are shorter operator radii for which a filtered sub-list
    (pairs closer than sub-radius + skin at ``reference``) is kept alongside;
    :meth:`pairs` hands each operator the shortest list that covers its radius.
    """

    radius: float
    skin: float
    indptr: np.ndarray
    indices: np.ndarray
    reference: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    builds: int = 1
    sub_radii: tuple[float, ...] = ()
    _sub: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        bad = [r for r in self.sub_radii if not 0.0 < r <= self.radius]
        if bad:
            raise ValueError(f"sub-list radii must be in (0, radius = {self.radius}], got {bad}")
        self.sub_radii = tuple(sorted(set(self.sub_radii) - {self.radius}))
        self._filter()

    @classmethod
    def build(cls, position: np.ndarray, radius: float, skin: float,
              bounds: tuple[np.ndarray, np.ndarray] | None = None,
              sub_radii: tuple[float, ...] = ()) -> NeighborList:
        """Search all pairs closer than ``radius + skin`` (grid limited to ``bounds``)."""
        if skin < 0.0:
            raise ValueError(f"neighbour skin must be >= 0, got {skin}")
        indptr, indices = find_pairs(position, radius + skin, bounds)
        return cls(radius, skin, indptr, indices, position.copy(), bounds, sub_radii=sub_radii)

    def _filter(self) -> None:
        """Build the sub-lists, longest first, up to three at a time in one filtering pass
        over the shortest list above them."""
        self._sub = {}
        source = (self.indptr, self.indices)
        radii = sorted(self.sub_radii, reverse=True)
        for start in range(0, len(radii), 3):
            group = radii[start:start + 3]
            lists = filter_pairs_multi(self.reference, *source, tuple(r + self.skin for r in group))
            self._sub.update(zip(group, lists, strict=True))
            source = lists[-1]

    def pairs(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """CSR ``(indptr, indices)`` holding at least every pair closer than ``radius``."""
        for r in self.sub_radii:
            if radius <= r:
                return self._sub[r]
        if radius > self.radius:
            raise ValueError(f"radius {radius} exceeds the neighbour list's {self.radius}")
        return self.indptr, self.indices

    def search_order(self, position: np.ndarray) -> np.ndarray:
        """Permutation sorting the particles along the Z-curve of this list's search cells
        (edge radius + skin, the grid :func:`find_pairs` uses at ``position``): then every
        cell holds a contiguous range of indices, which keeps neighbours close in memory
        and lets the search emit sorted rows (see :func:`_neighbour_cells`)."""
        lower, cell, _ = _grid(position, self.radius + self.skin, self.bounds)
        return morton_order(position, cell, lower)

    def is_valid_for(self, position: np.ndarray) -> bool:
        """True when no particle moved more than skin/2 since the build (same particle set)."""
        if position.shape != self.reference.shape:
            return False
        if self.skin == 0.0:
            return bool(np.array_equal(position, self.reference))
        return bool(_max_displacement2(position, self.reference) <= 0.25 * self.skin * self.skin)

    def update(self, position: np.ndarray) -> bool:
        """Rebuild the list if ``position`` is outside its validity; return True if rebuilt."""
        if self.is_valid_for(position):
            return False
        self.rebuild(position)
        return True

    def rebuild(self, position: np.ndarray) -> None:
        """Search the pairs again at ``position`` (e.g. after the particles were reordered)."""
        self.indptr, self.indices = find_pairs(position, self.radius + self.skin, self.bounds)
        self.reference = position.copy()
        self._filter()
        self.builds += 1

    def state(self) -> dict[str, np.ndarray | int]:
        """The positions of the last build (not copied: a rebuild copies new ones) and the
        build count."""
        return {"reference": self.reference, "builds": self.builds}

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Search the pairs at the stored reference positions (finite, of this list's
        dimension) and take the stored build count: the lists of the saved run."""
        reference = entry(state, "reference", np.float64, (None, self.reference.shape[1]),
                          finite=True)
        builds = int(entry(state, "builds", np.int64, low=1))
        self.rebuild(reference)
        self.builds = builds
