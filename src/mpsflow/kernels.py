"""Weight and kernel functions (equations.md sections 3 and 4).

* The MPS weight ``w(r) = r_e / r - 1`` (section 3, evaluated from r^2), used for the particle
  number density, the free-surface test, the MPS gradient and the MPS Laplacian.
* The quadratic SPH kernel of Johnson, Stryk & Beissel (1996) (section 4,
  the paper's eqs. 15-16) with support radius 2h, used for the SPH density,
  the divergence formulas and the SPH Laplacian.

The scalar functions are numba-compiled and inlined into the operator loops.
Invariants: w >= 0, and w = 0 outside 0 < r < r_e; W >= 0 with unit integral over its
support (alpha_d), W' <= 0 there and both 0 beyond 2h; no function branches on r, and
NaN propagates.
"""

from __future__ import annotations

import math

from numba import njit

#: Ratio of the quadratic kernel's support radius to h.
QUADRATIC_SUPPORT: float = 2.0


def quadratic_alpha(h: float, dim: int) -> float:
    """Normalisation alpha_d of the quadratic kernel (section 4): 1/h, 2/(pi h^2), 5/(4 pi h^3)."""
    if h <= 0.0:
        raise ValueError(f"kernel smoothing length must be positive, got {h}")
    if dim == 1:
        return 1.0 / h
    if dim == 2:
        return 2.0 / (math.pi * h * h)
    if dim == 3:
        return 5.0 / (4.0 * math.pi * h**3)
    raise ValueError(f"dimension must be 1, 2 or 3, got {dim}")


@njit(cache=True, inline="always")
def mps_weight(r2: float, re: float) -> float:
    """MPS weight w(r) = r_e/r - 1 for 0 < r < r_e, else 0 (section 3), of r2 = r^2.

    Written without a branch (the value is computed, then selected) so that the
    pair loops do not stall on mispredicted jumps at the cut-off; NaN propagates.
    """
    w = re / math.sqrt(re * re if r2 <= 0.0 else r2) - 1.0
    return 0.0 if (r2 <= 0.0 or r2 >= re * re) else w


@njit(cache=True, inline="always")
def quadratic_w(r: float, h: float, alpha: float) -> float:
    """Quadratic kernel W(r, h) = alpha_d (3/16 q^2 - 3/4 q + 3/4), q = r/h <= 2 (section 4)."""
    q = r / h
    if q >= 2.0:
        return 0.0
    return alpha * (0.1875 * q * q - 0.75 * q + 0.75)


@njit(cache=True, inline="always")
def quadratic_dw(r: float, h: float, alpha: float) -> float:
    """Radial derivative W'(r) = (alpha_d / h)(3/8 q - 3/4) <= 0 on q <= 2 (section 4)."""
    q = r / h
    if q >= 2.0:
        return 0.0
    return alpha / h * (0.375 * q - 0.75)


@njit(cache=True, inline="always")
def quadratic_dw_over_r(r: float, h: float, alpha: float) -> float:
    """W'(r) / r = (alpha_d / h)(3/(8h) - 3/(4r)) on 0 < r < 2h, else 0 (section 4).

    The factor of grad_i W_ij = (W'(r)/r) r_ij, written with one division by r and,
    like :func:`mps_weight`, without a branch. The constant (0.75 alpha_d / h) is
    divided by r, not 0.75 alone, so that the result stays finite wherever it is
    representable (a subnormal r overflowed 0.75 / r; a hypothesis example).
    """
    f = 0.375 * alpha / (h * h) - (0.75 * alpha / h) / (h if r <= 0.0 else r)
    return 0.0 if (r >= 2.0 * h or r <= 0.0) else f
