"""PPE source terms (equations.md sections 2, 6, 7 and 9).

A source term gives the velocity divergence D_i (1/s) that the pressure is to remove;
the PPE's right-hand side is then b_i = -(rho0/dt) D_i (section 7). The PND source is
written the same way: D_i = -gamma (n*_i - n0) / (n0 dt), so that
b_i = gamma rho0 (n*_i - n0) / (n0 dt^2) as in Koshizuka & Oka (1996). Writing every
scheme as an equivalent divergence lets probes report one comparable quantity.

A source term may change the PPE beyond its divergence: :meth:`SourceTerm.right_hand_side`
(b_i from D_i) and :meth:`SourceTerm.diagonal` (a term added to every row's diagonal,
as a compressibility or relaxation term does) are its hooks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .. import operators
from ..particles import DUMMY
from ..registry import Component, Registry, option
from .context import Lattice, SourceContext

SOURCE_TERMS: Registry[SourceTerm] = Registry("source term", "numerics.source")


class SourceTerm(Component):
    """A PPE source term: :meth:`divergence` gives D_i at the predicted state."""

    def radius(self, lattice: Lattice) -> float:
        """Reach of the source's neighbour sums (m)."""
        return lattice.kernel_reach

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        """D_i (1/s) of every particle; 0 on dummy particles."""
        raise NotImplementedError

    def right_hand_side(self, ctx: SourceContext, divergence: np.ndarray) -> np.ndarray:
        """b_i of the PPE from D_i: -(rho0/dt) D_i (section 7)."""
        return -(ctx.lattice.rho0 / ctx.dt) * divergence

    def diagonal(self, ctx: SourceContext) -> float:
        """A term (1/m^2) the source adds to the diagonal of every PPE row; 0 here."""
        return 0.0


class SPHDivergence(SourceTerm):
    """An SPH divergence formula of section 6, computed by :func:`operators.divergence`."""

    formula: ClassVar[int]

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        lat = ctx.lattice
        return operators.divergence(ctx.position, ctx.velocity, ctx.kind, ctx.density,
                                    *ctx.kernel_pairs, lat.h, lat.alpha, lat.mass,
                                    self.formula)


@SOURCE_TERMS.register
@dataclass(frozen=True)
class BDAF(SPHDivergence):
    """Basic divergence approximation formula (the paper's eq. 28)."""

    name = "bdaf"
    description = "basic SPH divergence: sum_j (m/rho_j) u_j . grad W_ij"
    citation = "the paper's eq. 28; equations.md section 6"
    formula = operators.BDAF


@SOURCE_TERMS.register
@dataclass(frozen=True)
class DDAF(SPHDivergence):
    """Difference divergence approximation formula (the paper's eq. 32)."""

    name = "ddaf"
    description = "difference SPH divergence: (1/rho_i) sum_j m (u_j - u_i) . grad W_ij"
    citation = "the paper's eq. 32; equations.md section 6"
    formula = operators.DDAF


@SOURCE_TERMS.register
@dataclass(frozen=True)
class SDAF(SPHDivergence):
    """Symmetric divergence approximation formula (the paper's eq. 36)."""

    name = "sdaf"
    description = "symmetric SPH divergence: rho_i sum_j m (u_i/rho_i^2 + u_j/rho_j^2) . grad W_ij"
    citation = "the paper's eq. 36; equations.md section 6"
    formula = operators.SDAF


@SOURCE_TERMS.register
@dataclass(frozen=True)
class PNDDeviation(SourceTerm):
    """Traditional MPS source from the PND deviation (section 9):
    D_i = -gamma (n*_i - n0) / (n0 dt)."""

    name = "pnd"
    description = "PND deviation: lap p = -gamma (rho/dt^2)(n* - n0)/n0"
    citation = "Koshizuka & Oka 1996, doi:10.13182/NSE96-A24205; equations.md section 9"
    relaxation: float = option("pnd_relaxation", 0.2, "gamma of the pnd source", "-",
                               gt=0, le=1)

    def radius(self, lattice: Lattice) -> float:
        return lattice.re_pnd

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        out = -self.relaxation * (ctx.pnd - ctx.lattice.n0) / (ctx.lattice.n0 * ctx.dt)
        out[ctx.kind == DUMMY] = 0.0
        return out
