"""Pressure gradients of the velocity correction u = u* - (dt/rho0) grad p
(equations.md sections 3, 6 and 8). Only fluid rows are computed; the others are 0."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import operators
from ..registry import Component, Registry
from .context import Lattice, StepPairs

GRADIENTS: Registry[PressureGradient] = Registry("pressure gradient", "numerics.gradient")


class PressureGradient(Component):
    """A pressure-gradient model: :meth:`gradient` gives <grad p>_i (Pa/m)."""

    def radius(self, lattice: Lattice) -> float:
        """Reach of the gradient's neighbour sum (m)."""
        raise NotImplementedError

    def gradient(self, position: np.ndarray, pressure: np.ndarray, kind: np.ndarray,
                 density: np.ndarray, step: StepPairs, lattice: Lattice) -> np.ndarray:
        """<grad p>_i at ``position`` (n x d), 0 on non-fluid rows."""
        raise NotImplementedError


@GRADIENTS.register
@dataclass(frozen=True)
class MPSGradient(PressureGradient):
    """MPS gradient (d/n0) sum_j (p_j - p_hat_i)(r_j - r_i) w_ij / r_ij^2 with
    p_hat_i the minimum over i and its neighbours within r_e (section 3)."""

    name = "mps"
    description = "MPS gradient with p_hat_i = min(p_i, p_j) over the neighbours"
    citation = "Koshizuka, Nobe & Oka 1998, Int. J. Numer. Meth. Fluids 26:751; equations.md " \
        "section 3"

    def radius(self, lattice: Lattice) -> float:
        return lattice.re_pnd

    def gradient(self, position: np.ndarray, pressure: np.ndarray, kind: np.ndarray,
                 density: np.ndarray, step: StepPairs, lattice: Lattice) -> np.ndarray:
        return operators.mps_gradient(position, pressure, kind, *step.pnd, lattice.re_pnd,
                                      lattice.n0)


@GRADIENTS.register
@dataclass(frozen=True)
class SPHSymmetricGradient(PressureGradient):
    """SPH symmetric gradient rho_i sum_j m (p_i/rho_i^2 + p_j/rho_j^2) grad_i W_ij, the
    negative adjoint of DDAF (section 6)."""

    name = "sph"
    description = "SPH symmetric gradient rho_i sum_j m (p_i/rho_i^2 + p_j/rho_j^2) grad W_ij"
    citation = "equations.md section 6 (discrete adjoints)"

    def radius(self, lattice: Lattice) -> float:
        return lattice.kernel_reach

    def gradient(self, position: np.ndarray, pressure: np.ndarray, kind: np.ndarray,
                 density: np.ndarray, step: StepPairs, lattice: Lattice) -> np.ndarray:
        return operators.sph_gradient(position, pressure, kind, density, *step.kernel,
                                      lattice.h, lattice.alpha, lattice.mass,
                                      operators.GRADIENT_SYMMETRIC)
