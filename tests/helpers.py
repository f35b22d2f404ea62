"""Helpers of the tests: reference operators the package itself does not need.

* :func:`sph_laplacian` applies the SPH Laplacian of equations.md section 5 to a scalar
  field, pair by pair; the PPE assembly evaluates the same pair weight
  (:func:`mpsflow.operators.sph_laplacian_factor`) in matrix form, and the tests check
  the matrix against this operator and the operator against the spec's tables.
* :func:`apply_v_cycle` applies one AMG V-cycle to a single right-hand side.
* :func:`fluid_inside_tank`: no fluid particle beyond the first wall layer (2D and 3D).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from mpsflow.compiled import FASTMATH, PARALLEL
from mpsflow.kernels import QUADRATIC_SUPPORT
from mpsflow.operators import sph_laplacian_factor
from mpsflow.particles import DUMMY, FLUID
from mpsflow.pressure.amg import Hierarchy, v_cycle_function
from mpsflow.rows import squared_distance
from mpsflow.simulation import Simulation


@njit(cache=True, inline="always")
def sph_laplacian_weight(r, h, dw_scale, eta):
    """Pair weight -2 F_ij >= 0 of the SPH Laplacian (section 5) times a constant
    (:func:`~mpsflow.operators.sph_laplacian_factor`), 0 outside 0 < r < 2h.

    Coincident particles (r = 0) get weight 0 (their F_ij is undefined when eta = 0);
    NaN propagates.
    """
    f = sph_laplacian_factor(h if r == 0.0 else r, h, dw_scale, eta)
    return 0.0 if (r == 0.0 or r >= QUADRATIC_SUPPORT * h) else f


@njit(cache=True, parallel=PARALLEL, fastmath=FASTMATH)
def sph_laplacian(position, field, kind, indptr, indices, h, alpha, eta, volume):
    """SPH (Morris / Cummins-Rudman) Laplacian of a scalar field (section 5, the paper's eq. 12).

    <lap phi>_i = sum_j 2 V (phi_i - phi_j) F_ij with uniform volume V = m / rho0 (which
    keeps the PPE matrix symmetric); fluid and wall neighbours, dummy rows 0.
    """
    n = position.shape[0]
    out = np.zeros(n)
    dw_scale = volume * alpha / h  # V alpha_d / h, the weight's constant
    for i in prange(n):
        if kind[i] == DUMMY:
            continue
        s = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if kind[j] == DUMMY:
                continue
            r2 = squared_distance(position, i, j)
            r = np.sqrt(r2)
            if r >= 2.0 * h:
                continue
            s += sph_laplacian_weight(r, h, dw_scale, eta) * (field[j] - field[i])
        out[i] = s
    return out


def apply_v_cycle(hierarchy: Hierarchy, matrix: sp.csr_matrix, rhs: np.ndarray) -> np.ndarray:
    """One V-cycle of ``hierarchy``, smoothing ``matrix`` on the finest level, applied to
    ``rhs`` once (see :func:`mpsflow.pressure.amg.v_cycle_function` for repeated applications)."""
    return v_cycle_function(hierarchy, matrix)(rhs)


def fluid_inside_tank(sim: Simulation) -> bool:
    """True when no fluid particle has passed the centre line of the first wall layer.

    The first wall layer's centres lie l0/2 outside the tank's inner faces; a fluid
    particle beyond them has gone through the wall.
    """
    tank = sim.config.tank
    assert tank is not None
    pos = sim.state.position[sim.state.kind == FLUID]
    lower = np.asarray(tank.lower) - 0.5 * sim.spacing
    upper = np.asarray(tank.upper) + 0.5 * sim.spacing
    inside = (pos >= lower).all(axis=1) & (pos[:, :-1] <= upper[:-1]).all(axis=1)
    return bool(inside.all())
