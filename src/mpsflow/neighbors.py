"""Cell-linked-list neighbour search (equations.md section 8, step 1).

One search per step serves every operator: the list holds all pairs closer
than ``radius + skin`` at the positions it was built from, and each operator
recomputes the current distance and applies its own radius. The skin makes
the list a Verlet list: it stays valid until some particle has moved more
than ``skin / 2`` since the build, which :meth:`NeighborList.update` checks.

The search is O(N): particles are binned into cubic cells of edge
``radius + skin`` by a counting sort, and each particle scans the 3^d cells
around its own. Both passes are numba-parallel over particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange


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


@njit(cache=True, parallel=True)
def _count_pairs(position, lower, cell_size, shape, offsets, cell_start, cell_particles, r2max):
    n, d = position.shape
    counts = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        ci = np.empty(d, dtype=np.int64)
        for k in range(d):
            ck = int((position[i, k] - lower[k]) / cell_size)
            ci[k] = min(max(ck, 0), shape[k] - 1)
        count = 0
        for o in range(offsets.shape[0]):
            c = 0
            stride = 1
            inside = True
            for k in range(d):
                ck = ci[k] + offsets[o, k]
                if ck < 0 or ck >= shape[k]:
                    inside = False
                    break
                c += ck * stride
                stride *= shape[k]
            if not inside:
                continue
            for s in range(cell_start[c], cell_start[c + 1]):
                j = cell_particles[s]
                if j == i:
                    continue
                r2 = 0.0
                for k in range(d):
                    dx = position[j, k] - position[i, k]
                    r2 += dx * dx
                if r2 < r2max:
                    count += 1
        counts[i] = count
    return counts


@njit(cache=True, parallel=True)
def _fill_pairs(
    position, lower, cell_size, shape, offsets, cell_start, cell_particles, r2max, indptr, indices
):
    n, d = position.shape
    for i in prange(n):
        ci = np.empty(d, dtype=np.int64)
        for k in range(d):
            ck = int((position[i, k] - lower[k]) / cell_size)
            ci[k] = min(max(ck, 0), shape[k] - 1)
        pos = indptr[i]
        for o in range(offsets.shape[0]):
            c = 0
            stride = 1
            inside = True
            for k in range(d):
                ck = ci[k] + offsets[o, k]
                if ck < 0 or ck >= shape[k]:
                    inside = False
                    break
                c += ck * stride
                stride *= shape[k]
            if not inside:
                continue
            for s in range(cell_start[c], cell_start[c + 1]):
                j = cell_particles[s]
                if j == i:
                    continue
                r2 = 0.0
                for k in range(d):
                    dx = position[j, k] - position[i, k]
                    r2 += dx * dx
                if r2 < r2max:
                    indices[pos] = j
                    pos += 1
        # sort the row so that every operator visits neighbours in the same order
        row = indices[indptr[i] : indptr[i + 1]]
        row.sort()


def _cell_offsets(dim: int) -> np.ndarray:
    """All 3^d offsets in {-1, 0, 1}^d."""
    grids = np.meshgrid(*([np.array([-1, 0, 1])] * dim), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1).astype(np.int64)


def find_pairs(position: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the CSR neighbour list (indptr, indices) of all pairs i != j with r_ij < radius.

    Rows are sorted by neighbour index. ``indptr`` has N + 1 entries.
    """
    if radius <= 0.0:
        raise ValueError(f"neighbour radius must be positive, got {radius}")
    position = np.ascontiguousarray(position, dtype=np.float64)
    n, dim = position.shape
    if n == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lower = position.min(axis=0)
    extent = position.max(axis=0) - lower
    shape = (np.floor(extent / radius).astype(np.int64) + 1).astype(np.int64)
    _, cell_start, cell_particles = _bin_particles(position, lower, radius, shape)
    offsets = _cell_offsets(dim)
    r2max = radius * radius
    counts = _count_pairs(
        position, lower, radius, shape, offsets, cell_start, cell_particles, r2max
    )
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(indptr[-1], dtype=np.int64)
    _fill_pairs(
        position, lower, radius, shape, offsets, cell_start, cell_particles, r2max, indptr, indices
    )
    return indptr, indices


def morton_order(position: np.ndarray, cell: float) -> np.ndarray:
    """Permutation that sorts particles along a Z-order (Morton) curve of cells of edge ``cell``.

    Sorting particles this way keeps neighbours close in memory, which makes
    every neighbour loop cache-friendly.
    """
    lower = position.min(axis=0)
    coords = np.floor((position - lower) / cell).astype(np.uint64)
    code = np.zeros(position.shape[0], dtype=np.uint64)
    dim = position.shape[1]
    bits = 21 if dim == 3 else 31
    for b in range(bits):
        for k in range(dim):
            bit = (coords[:, k] >> np.uint64(b)) & np.uint64(1)
            code |= bit << np.uint64(b * dim + k)
    return np.argsort(code, kind="stable")


@dataclass
class NeighborList:
    """A Verlet neighbour list: all pairs closer than ``radius + skin`` at ``reference``.

    Valid for any positions where no particle has moved more than
    ``skin / 2`` from ``reference``; :meth:`update` rebuilds when that fails.
    """

    radius: float
    skin: float
    indptr: np.ndarray
    indices: np.ndarray
    reference: np.ndarray
    builds: int = 1

    @classmethod
    def build(cls, position: np.ndarray, radius: float, skin: float) -> NeighborList:
        """Search all pairs closer than ``radius + skin``."""
        if skin < 0.0:
            raise ValueError(f"neighbour skin must be >= 0, got {skin}")
        indptr, indices = find_pairs(position, radius + skin)
        return cls(radius, skin, indptr, indices, position.copy())

    def is_valid_for(self, position: np.ndarray) -> bool:
        """True when no particle moved more than skin/2 since the build (same particle set)."""
        if position.shape != self.reference.shape:
            return False
        if self.skin == 0.0:
            return bool(np.array_equal(position, self.reference))
        disp2 = np.einsum("ij,ij->i", position - self.reference, position - self.reference)
        return bool(disp2.max(initial=0.0) <= 0.25 * self.skin * self.skin)

    def update(self, position: np.ndarray) -> bool:
        """Rebuild the list if ``position`` is outside its validity; return True if rebuilt."""
        if self.is_valid_for(position):
            return False
        self.indptr, self.indices = find_pairs(position, self.radius + self.skin)
        self.reference = position.copy()
        self.builds += 1
        return True
