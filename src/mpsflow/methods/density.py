"""Density models: the rho_i that enters the SPH sums of the source terms (equations.md
sections 4 and 15).

Every model gives dummy particles rho0 (they take no part in the SPH sums) and
returns a new array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import operators
from ..particles import DUMMY
from ..registry import Component, Registry
from .context import Lattice, Pairs

DENSITY_MODELS: Registry[DensityModel] = Registry("density model", "numerics.density_model")


class DensityModel(Component):
    """A density model: :meth:`density` gives rho_i of every particle (kg/m^3)."""

    def radius(self, lattice: Lattice) -> float:
        """Reach of the model's neighbour sum (m); 0 for a model without one."""
        return 0.0

    def values(self, position: np.ndarray, kind: np.ndarray, pnd: np.ndarray,
               kernel_pairs: Pairs, lattice: Lattice) -> np.ndarray:
        """rho_i before the dummy particles are set to rho0 (a new array)."""
        raise NotImplementedError

    def density(self, position: np.ndarray, kind: np.ndarray, pnd: np.ndarray,
                kernel_pairs: Pairs, lattice: Lattice) -> np.ndarray:
        """rho_i, with rho0 on dummy particles; ``kernel_pairs`` holds every pair
        within 2h at ``position`` and ``pnd`` the particle number density there."""
        rho = self.values(position, kind, pnd, kernel_pairs, lattice)
        rho[kind == DUMMY] = lattice.rho0
        return rho


@DENSITY_MODELS.register
@dataclass(frozen=True)
class SummationDensity(DensityModel):
    """rho_i = sum_j m W_ij over fluid and wall particles, self term included (section 4)."""

    name = "summation"
    description = "SPH summation rho_i = sum_j m W_ij (fluid and wall, self term included)"
    citation = "equations.md sections 4 and 15 (the paper's default)"

    def radius(self, lattice: Lattice) -> float:
        return lattice.kernel_reach

    def values(self, position: np.ndarray, kind: np.ndarray, pnd: np.ndarray,
               kernel_pairs: Pairs, lattice: Lattice) -> np.ndarray:
        return operators.sph_density(position, kind, *kernel_pairs, lattice.h, lattice.alpha,
                                     lattice.mass, False)


@DENSITY_MODELS.register
@dataclass(frozen=True)
class ConstantDensity(DensityModel):
    """rho_i = rho0 everywhere."""

    name = "constant"
    description = "constant rho_i = rho0"
    citation = "equations.md section 15 (sensitivity case)"

    def values(self, position: np.ndarray, kind: np.ndarray, pnd: np.ndarray,
               kernel_pairs: Pairs, lattice: Lattice) -> np.ndarray:
        return np.full(position.shape[0], lattice.rho0)


@DENSITY_MODELS.register
@dataclass(frozen=True)
class PNDDensity(DensityModel):
    """rho_i = rho0 n_i / n0, from the particle number density (section 3)."""

    name = "pnd"
    description = "from the particle number density, rho_i = rho0 n_i / n0"
    citation = "Koshizuka & Oka 1996, doi:10.13182/NSE96-A24205; equations.md section 15"

    def radius(self, lattice: Lattice) -> float:
        return lattice.re_pnd

    def values(self, position: np.ndarray, kind: np.ndarray, pnd: np.ndarray,
               kernel_pairs: Pairs, lattice: Lattice) -> np.ndarray:
        return lattice.rho0 * pnd / lattice.n0
