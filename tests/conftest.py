"""Shared lattice fixtures for the physics unit tests.

Every lattice is an ideal square (2D) or cubic (3D) lattice of spacing ``l0``
with particle index ``i`` at integer coordinates ``lattice.coords[i]``. The
spec (equations.md sections 3-6) defines n0, lambda and the correction tensor
on exactly this lattice, so an interior particle (one whose whole support lies
inside the lattice) must reproduce them.

The builders are cached per argument tuple and session-scoped so that the
``hypothesis`` tests may use them; tests must not modify the arrays in place
(copy first, e.g. for the collision model).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest

from mpsflow.compiled import clear_stale_cache
from mpsflow.kernels import quadratic_alpha
from mpsflow.neighbors import find_pairs
from mpsflow.particles import FLUID

# Kernels cached from older sources are compiled afresh (as the command line does).
clear_stale_cache()

#: Lattice spacing used throughout (m), as in the brief: l0 = 0.01.
L0: float = 0.01
#: Reference density (kg/m^3), equations.md section 10.
RHO0: float = 1000.0


@dataclass(frozen=True)
class Lattice:
    """A regular lattice of fluid particles with a CSR neighbour list of radius ``radius``."""

    position: np.ndarray  # (N, d) in metres
    coords: np.ndarray  # (N, d) integer lattice coordinates
    shape: tuple[int, ...]
    l0: float
    radius: float
    indptr: np.ndarray
    indices: np.ndarray

    @property
    def n(self) -> int:
        return self.position.shape[0]

    @property
    def dim(self) -> int:
        return self.position.shape[1]

    @property
    def kind(self) -> np.ndarray:
        """All particles are fluid (a fresh array each call)."""
        return np.full(self.n, FLUID, dtype=np.int8)

    def index(self, *ijk: int) -> int:
        """Particle index of integer lattice coordinates (negative values count from the end)."""
        ijk = tuple(k % s for k, s in zip(ijk, self.shape, strict=True))
        return int(np.ravel_multi_index(ijk, self.shape))

    def interior(self, margin: float) -> np.ndarray:
        """Mask of particles at least ``margin`` (in units of l0) from every lattice edge."""
        upper = np.array(self.shape) - 1
        dist = np.minimum(self.coords, upper - self.coords).min(axis=1)
        return dist >= margin - 1e-9

    def depth_from_top(self) -> np.ndarray:
        """Integer depth (in l0) below the top row (largest last coordinate)."""
        return self.shape[-1] - 1 - self.coords[:, -1]


@functools.cache
def _build_lattice(shape: tuple[int, ...], l0: float, radius_l0: float) -> Lattice:
    grids = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    coords = np.stack([g.ravel() for g in grids], axis=1).astype(np.int64)
    position = coords.astype(np.float64) * l0
    radius = radius_l0 * l0
    indptr, indices = find_pairs(position, radius)
    return Lattice(position, coords, tuple(shape), l0, radius, indptr, indices)


@pytest.fixture(scope="session")
def make_lattice():
    """Factory ``make_lattice(shape, radius_l0=4.05, l0=L0)`` of cached regular lattices.

    The neighbour radius 4.05 l0 covers every operator radius used in the
    tests (2h = 2.6 l0 at h = 1.3 l0, r_e = 2.1 l0 and 4.0 l0).
    """

    def factory(shape, radius_l0: float = 4.05, l0: float = L0) -> Lattice:
        return _build_lattice(tuple(int(s) for s in shape), float(l0), float(radius_l0))

    return factory


@pytest.fixture(scope="session")
def lattice2d(make_lattice) -> Lattice:
    """41 x 41 square lattice, l0 = 0.01 m (interior = at least 5 l0 from the edge)."""
    return make_lattice((41, 41))


@pytest.fixture(scope="session")
def lattice3d(make_lattice) -> Lattice:
    """13 x 13 x 13 cubic lattice, l0 = 0.01 m, neighbour radius 3.15 l0."""
    return make_lattice((13, 13, 13), radius_l0=3.15)


@pytest.fixture(scope="session")
def half_plane(make_lattice) -> Lattice:
    """41 wide x 20 deep lattice whose top row is a free surface (nothing above it).

    Used for the free-surface tables of equations.md section 6: the probe column
    is the centre column (x index 20); the bottom row is 19 l0 below the
    surface, far outside every support, so it does not affect the probes.
    """
    return make_lattice((41, 20), radius_l0=2.65)


@pytest.fixture(scope="session")
def sph_params():
    """Factory ``sph_params(h_l0, dim)`` -> (h, alpha, eta, mass) with the spec's defaults.

    eta = 0.1 h (section 5), mass m = rho0 l0^d (section 1).
    """

    def factory(h_l0: float = 1.3, dim: int = 2, l0: float = L0):
        h = h_l0 * l0
        return h, quadratic_alpha(h, dim), 0.1 * h, RHO0 * l0**dim

    return factory


def disordered_points(rng: np.random.Generator, shape, jitter: float, l0: float = L0) -> np.ndarray:
    """A lattice of spacing l0 with every particle displaced uniformly by up to ``jitter`` l0."""
    grids = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    coords = np.stack([g.ravel() for g in grids], axis=1).astype(np.float64)
    return (coords + rng.uniform(-jitter, jitter, coords.shape)) * l0


@pytest.fixture(scope="session")
def make_disordered():
    """Factory ``make_disordered(seed, shape, jitter)`` -> positions of a jittered lattice."""

    def factory(seed: int, shape, jitter: float = 0.3, l0: float = L0) -> np.ndarray:
        return disordered_points(np.random.default_rng(seed), shape, jitter, l0)

    return factory
