"""Particle shifting: a small displacement of fluid particles toward uniform spacing
after the pressure correction (issue 24; docs/surface-and-shifting.md).

A shifting model moves fluid particles at the end of the step, at r^{n+1}; ``none``
leaves them where the projection put them (the paper's method). The Fickian models
move particle i down the gradient of the particle concentration
C_i = sum_j V0 W_ij (quadratic kernel of section 4, self term included, every kind
counting as j: wall and dummy layers fill the support at a wall as the fluid does):

    delta r_i = -D grad C_i,   D = A h |u_i| dt            (Lind et al. 2012)

At the free surface the concentration falls off by construction, and the shift along
the surface normal n_i is removed, delta r_i <- (I - n_i n_i) delta r_i, for the
particles flagged surface and those within 2h of one. The normal is that of the
concentration field, n_i = -<grad C>_i / |<grad C>_i| with the SPH difference gradient
<grad C>_i = sum_j V0 (C_j - C_i) grad_i W_ij over fluid and wall particles j (whose C
is complete, unlike the outer dummies'). |delta r_i| is capped (``shifting_max``).
Wall and dummy particles never move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit, prange

from ..compiled import PARALLEL
from ..kernels import quadratic_dw_over_r, quadratic_w
from ..operators import solve_corrected, sph_density
from ..particles import DUMMY, FLUID
from ..registry import SPACING_UNIT, Component, Registry, option
from ..rows import pair_difference
from .context import Lattice, StepPairs

SHIFTING_MODELS: Registry[ShiftingModel] = Registry("particle shifting", "numerics.shifting")


class ShiftingModel(Component):
    """A particle-shifting model: :meth:`shift` moves fluid particles in place."""

    def radius(self, lattice: Lattice) -> float:
        """Reach of the model's neighbour sums (m); 0 for none."""
        return 0.0

    def shift(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
              surface: np.ndarray, step: StepPairs, lattice: Lattice, dt: float) -> None:
        """Move fluid particles of ``position`` (and correct ``velocity``, if the model
        does) in place; ``surface`` are this step's free-surface flags and ``step`` the
        neighbour lists at r* (their Verlet list covers the short moves since)."""
        raise NotImplementedError


@SHIFTING_MODELS.register
@dataclass(frozen=True)
class NoShifting(ShiftingModel):
    """No shifting: the particles move with the fluid only."""

    name = "none"
    description = "no shifting"
    citation = "the paper's method; equations.md section 8"

    def shift(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
              surface: np.ndarray, step: StepPairs, lattice: Lattice, dt: float) -> None:
        return None


@njit(cache=True, inline="always")
def _concentration_gradient(position, kind, conc, indptr, indices, i, h, alpha, volume,  # noqa: ANN001, ANN202, PLR0913
                            corrected):
    """<grad C>_i = sum_j V0 (C_j - C_i) grad_i W_ij over fluid and wall j, or with
    ``corrected`` that sum times the inverse of the corrective matrix
    sum_j V0 (r_j - r_i) x grad_i W_ij: the gradient of the surface normal in
    :func:`shift_displacement`, summed only on the rows that need one."""
    d = position.shape[1]
    gx = gy = gz = 0.0
    mxx = mxy = mxz = myy = myz = mzz = 0.0
    for p in range(indptr[i], indptr[i + 1]):
        j = indices[p]
        if kind[j] == DUMMY:
            continue
        dx, dy, dz = pair_difference(position, i, j)
        f = -volume * quadratic_dw_over_r(math.sqrt(dx * dx + dy * dy + dz * dz), h, alpha)
        dc = conc[j] - conc[i]
        gx += f * dc * dx
        gy += f * dc * dy
        gz += f * dc * dz
        mxx += f * dx * dx
        mxy += f * dx * dy
        mxz += f * dx * dz
        myy += f * dy * dy
        myz += f * dy * dz
        mzz += f * dz * dz
    if corrected:
        return solve_corrected((mxx, mxy, mxz, myy, myz, mzz), (gx, gy, gz), d, 1.0, 1e-6)
    return gx, gy, gz


@njit(cache=True, parallel=PARALLEL)
def shift_displacement(position, velocity, kind, surface, conc, indptr, indices, h, alpha,  # noqa: ANN001, ANN201, PLR0913
                       volume, coefficient, tensile, exponent, w_spacing, corrected,
                       max_shift, dt):
    """delta r_i (n x d) of the Fickian shift on fluid rows, 0 on the others.

    delta r_i = -A h |u_i| dt grad C_i with
    grad C_i = sum_j V0 (1 + R (W_ij / W(l0))^m) grad_i W_ij (every kind as j; R =
    ``tensile``, m = ``exponent``; Lind et al. 2012, with Monaghan's tensile term).
    Where i is flagged ``surface`` or is within 2h of a flagged particle, the
    component along n_i = -g_i / |g_i| is removed, g_i the gradient of the field C
    (fluid and wall j): the SPH difference gradient, or with ``corrected`` that
    gradient times the inverse of the corrective matrix sum_j V0 (r_j - r_i) x grad_i W_ij
    (Randles & Libersky 1996; Khayyer, Gotoh & Shimizu 2017). A surface row with
    g_i = 0 (no normal) does not move. |delta r_i| <= ``max_shift``.

    Invariants: 0 on the interior of the ideal lattice (the pair terms cancel) and
    whenever u_i = 0; delta r_i . n_i = 0 on the surface rows.
    """
    n, d = position.shape
    out = np.zeros((n, d))
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        speed = 0.0
        for k in range(d):
            speed += velocity[i, k] * velocity[i, k]
        diffusion = coefficient * h * math.sqrt(speed) * dt
        if diffusion == 0.0:
            continue
        near = surface[i]
        cx = cy = cz = 0.0  # grad C_i (with the tensile term)
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            dx, dy, dz = pair_difference(position, i, j)  # r_j - r_i
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            # V0 grad_i W_ij = f (r_j - r_i), f = -V0 W'/r >= 0 (0 beyond 2h): toward j
            f = -volume * quadratic_dw_over_r(r, h, alpha)
            if tensile != 0.0:
                f *= 1.0 + tensile * (quadratic_w(r, h, alpha) / w_spacing) ** exponent
            cx += f * dx
            cy += f * dy
            cz += f * dz
            near |= surface[j] and r < 2.0 * h
        sx, sy, sz = -diffusion * cx, -diffusion * cy, -diffusion * cz
        if near:
            gx, gy, gz = _concentration_gradient(position, kind, conc, indptr, indices, i, h,
                                                 alpha, volume, corrected)
            norm = math.sqrt(gx * gx + gy * gy + gz * gz)
            if norm == 0.0:
                continue
            nx, ny, nz = gx / norm, gy / norm, gz / norm
            dot = sx * nx + sy * ny + sz * nz
            sx, sy, sz = sx - dot * nx, sy - dot * ny, sz - dot * nz
        length = math.sqrt(sx * sx + sy * sy + sz * sz)
        scale = max_shift / length if length > max_shift else 1.0
        out[i, 0] = scale * sx
        if d > 1:
            out[i, 1] = scale * sy
        if d > 2:
            out[i, 2] = scale * sz
    return out


@njit(cache=True, parallel=PARALLEL)
def taylor_velocity_change(position, velocity, kind, shift, indptr, indices, h, alpha,  # noqa: ANN001, ANN201
                           volume):
    """(delta r_i . grad) u_i (n x d) on fluid rows that moved, 0 elsewhere: the
    first-order Taylor correction of the velocity to the shifted position (Lind et
    al. 2012), <grad u>_i = sum_j V0 (u_j - u_i) x grad_i W_ij over fluid and wall j.
    Invariant: 0 for a uniform velocity field."""
    n, d = position.shape
    out = np.zeros((n, d))
    for i in prange(n):
        if kind[i] != FLUID:
            continue
        moved = 0.0
        for k in range(d):
            moved += abs(shift[i, k])
        if moved == 0.0:
            continue
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if kind[j] == DUMMY:
                continue
            dx, dy, dz = pair_difference(position, i, j)
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            # V0 delta r . grad_i W_ij = -V0 (W'/r) delta r . (r_j - r_i)
            proj = shift[i, 0] * dx
            if d > 1:
                proj += shift[i, 1] * dy
            if d > 2:
                proj += shift[i, 2] * dz
            g = -volume * quadratic_dw_over_r(r, h, alpha) * proj
            for k in range(d):
                out[i, k] += g * (velocity[j, k] - velocity[i, k])
    return out


@njit(cache=True, parallel=PARALLEL)
def _apply(position, velocity, shift, change):  # noqa: ANN001, ANN202
    """r += delta r and u += delta u in place, in one pass."""
    n, d = position.shape
    for i in prange(n):
        for k in range(d):
            position[i, k] += shift[i, k]
            velocity[i, k] += change[i, k]


@dataclass(frozen=True)
class FickianShifting(ShiftingModel):
    """The Fickian shift of the module docstring; subclasses fix the tensile term and
    the normal's gradient (``corrected``)."""

    coefficient: float = option("shifting_coefficient", 2.0,
                                "A of the Fickian shifts: D = A h |u| dt", "-", gt=0)
    max_shift: float = option("shifting_max", 0.2, "cap on |delta r| of a shift",
                              SPACING_UNIT, gt=0)
    velocity_correction: bool = option(
        "shifting_velocity_correction", False,
        "correct u to the shifted position: u += (delta r . grad) u", "-", bool)
    corrected: ClassVar[bool] = False

    def radius(self, lattice: Lattice) -> float:
        return lattice.kernel_reach

    def tensile_term(self) -> tuple[float, float]:
        """(R, m) of the factor 1 + R (W_ij / W(l0))^m in grad C (R = 0: none)."""
        return 0.0, 1.0

    def displacement(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
                     surface: np.ndarray, pairs: tuple[np.ndarray, np.ndarray],
                     lattice: Lattice, dt: float) -> np.ndarray:
        """delta r (n x d) at ``position``, before it is applied."""
        h, alpha, volume = lattice.h, lattice.alpha, lattice.volume
        conc = sph_density(position, kind, *pairs, h, alpha, volume, True)  # C_i
        tensile, exponent = self.tensile_term()
        return shift_displacement(position, velocity, kind, surface, conc, *pairs, h, alpha,
                                  volume, self.coefficient, tensile, exponent,
                                  quadratic_w(lattice.l0, h, alpha), self.corrected,
                                  self.max_shift, dt)

    def shift(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
              surface: np.ndarray, step: StepPairs, lattice: Lattice, dt: float) -> None:
        pairs = step.within(lattice.kernel_reach)
        dr = self.displacement(position, velocity, kind, surface, pairs, lattice, dt)
        du = (taylor_velocity_change(position, velocity, kind, dr, *pairs, lattice.h,
                                     lattice.alpha, lattice.volume)
              if self.velocity_correction else np.zeros_like(velocity))
        _apply(position, velocity, dr, du)


@SHIFTING_MODELS.register
@dataclass(frozen=True)
class LindShifting(FickianShifting):
    """Lind et al. (2012): grad C with the tensile term R (W_ij / W(l0))^m, the normal
    from the SPH gradient of C."""

    name = "fickian"
    description = "Fickian shift -A h |u| dt grad C, tangential only at the free surface"
    citation = "Lind, Xu, Stansby & Rogers 2012, J. Comput. Phys. 231:1499, " \
        "doi:10.1016/j.jcp.2011.10.027; docs/surface-and-shifting.md"
    tensile: float = option("shifting_tensile", 0.2,
                            "R of fickian's tensile term R (W_ij / W(l0))^m", "-", ge=0)
    exponent: int = option("shifting_tensile_exponent", 4,
                           "m of fickian's tensile term R (W_ij / W(l0))^m", "-", int, ge=1)

    def tensile_term(self) -> tuple[float, float]:
        return self.tensile, float(self.exponent)


@SHIFTING_MODELS.register
@dataclass(frozen=True)
class OptimizedShifting(FickianShifting):
    """Optimized particle shifting (OPS, Khayyer, Gotoh & Shimizu 2017): grad C
    without the tensile term, the normal from the corrective-matrix gradient of C."""

    name = "optimized"
    description = "OPS: Fickian shift, no tensile term, normal from the corrected grad C"
    citation = "Khayyer, Gotoh & Shimizu 2017, J. Comput. Phys. 332:236, " \
        "doi:10.1016/j.jcp.2016.12.005; docs/surface-and-shifting.md"
    corrected: ClassVar[bool] = True
