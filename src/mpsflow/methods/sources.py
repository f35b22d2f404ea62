"""PPE source terms (equations.md sections 2, 6, 7 and 9).

A source term gives the velocity divergence D_i (1/s) that the pressure is to remove;
the PPE's right-hand side is then b_i = -(rho0/dt) D_i (section 7). The PND source is
written the same way: D_i = -gamma (n*_i - n0) / (n0 dt), so that
b_i = gamma rho0 (n*_i - n0) / (n0 dt^2) as in Koshizuka & Oka (1996). Writing every
scheme as an equivalent divergence lets probes report one comparable quantity.

A source term may change the PPE beyond its divergence: :meth:`SourceTerm.right_hand_side`
(b_i from D_i) and :meth:`SourceTerm.diagonal` (a term added to every row's diagonal,
as a compressibility or relaxation term does) are its hooks.

The modern sources (``mixed``, ``hs``, ``ecs``, ``kk``; docs/methods.md) are written the
same way; every term of theirs is on the right-hand side (none uses the diagonal).
With n the PND, a PPE of the form lap p = -(rho/(n0 dt)) Dn/Dt + ... becomes
D_i = -(1/n0) Dn_i/Dt + ..., and a deviation term -gamma (rho/dt^2)(n - n0)/n0 becomes
D_i = -gamma (n - n0)/(n0 dt). Wall particles get rows like fluid particles (their n*
counts the dummies behind them); dummy particles get 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal, get_args

import numpy as np

from .. import operators
from ..particles import DUMMY
from ..pnd_rate import mps_divergence, pnd_rate
from ..registry import SPACING_UNIT, Component, Registry, option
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
        return sph_divergence(ctx, self.formula)


def sph_divergence(ctx: SourceContext, formula: int) -> np.ndarray:
    """BDAF, DDAF or SDAF (``operators.DIVERGENCE_FORMULAS``) of u* at r* (section 6)."""
    lat = ctx.lattice
    return operators.divergence(ctx.position, ctx.velocity, ctx.kind, ctx.density,
                                *ctx.kernel_pairs, lat.h, lat.alpha, lat.mass, formula)


def deviation_divergence(ctx: SourceContext, pnd: np.ndarray, gamma: float) -> np.ndarray:
    """The PND-deviation term as a divergence, -gamma (n_i - n0) / (n0 dt) (section 9),
    of the PND ``pnd``; 0 on dummy particles. In the PPE it is the right-hand side
    gamma rho0 (n_i - n0) / (n0 dt^2): positive (a push outward) where n_i > n0."""
    out = -gamma * (pnd - ctx.lattice.n0) / (ctx.lattice.n0 * ctx.dt)
    out[ctx.kind == DUMMY] = 0.0
    return out


def pnd_rate_divergence(ctx: SourceContext) -> tuple[np.ndarray, np.ndarray]:
    """(Dn/Dt, -(1/n0) Dn/Dt) at (r*, u*): the PND's rate of change (1/s, section 9 and
    :func:`mpsflow.pnd_rate.pnd_rate`) and the HS source as a divergence."""
    lat = ctx.lattice
    rate = pnd_rate(ctx.position, ctx.velocity, ctx.kind, *ctx.pairs_within_re(),
                    lat.re_pnd)
    return rate, -rate / lat.n0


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
        return deviation_divergence(ctx, ctx.pnd, self.relaxation)


#: Divergence forms the mixed source combines with its PND term.
MixedForm = Literal["bdaf", "ddaf", "sdaf", "mps"]


@SOURCE_TERMS.register
@dataclass(frozen=True)
class Mixed(SourceTerm):
    """Mixed source of Tanaka & Masunaga (2010), J. Comput. Phys. 229,
    doi:10.1016/j.jcp.2010.02.011 (section 9):

        lap p = (rho/dt) div u* - gamma (rho/dt^2) (n* - n0)/n0,
        D_i = div_i u* - gamma (n*_i - n0) / (n0 dt),

    with div u* by BDAF, DDAF, SDAF (section 6) or the MPS divergence
    (d/n0) sum (u_j - u_i).(r_j - r_i) w_ij / r_ij^2 (:func:`mpsflow.pnd_rate.mps_divergence`).
    Both terms on the right-hand side; no (1 - gamma) factor on the divergence (as in
    the paper; rubensamarojr/polymps ``solvePressurePoissonPndDivU`` has one). gamma = 0
    gives the divergence form alone, bit for bit.

    A fixed gamma is per step, so the PND term's pressure goes with gamma / dt^2. With a
    relaxation time tau > 0 (``mixed_relaxation_time``, tau = value x l0; the default)
    gamma is (dt / tau)^2, at most 1: the term's pressure, rho (n* - n0) / (n0 tau^2)
    times the inverse Laplacian, is then the same at every dt (docs/methods.md, "mixed");
    ``mixed_relaxation_time = 0`` gives Tanaka & Masunaga's fixed gamma.
    """

    name = "mixed"
    description = "divergence plus PND deviation: div u* - gamma (n* - n0)/(n0 dt)"
    citation = ("Tanaka & Masunaga 2010, J. Comput. Phys. 229, doi:10.1016/j.jcp.2010.02.011; "
                "docs/methods.md")
    form: MixedForm = option("mixed_divergence", "ddaf",
                             f"divergence of the mixed source: {', '.join(get_args(MixedForm))}",
                             "-", annotation=MixedForm)
    relaxation: float = option("mixed_relaxation", 0.01,
                               "gamma of the mixed source's PND term, per step (used while "
                               "mixed_relaxation_time = 0)", "-",
                               superseded_by="mixed_relaxation_time", ge=0, le=1)
    relaxation_time: float = option(
        "mixed_relaxation_time", 0.4, "tau of the mixed source's PND term in s per metre of "
        "spacing (tau = value x l0); > 0 replaces gamma by (dt / tau)^2, at most 1; 0: the "
        "fixed gamma mixed_relaxation", SPACING_UNIT, ge=0, le=100)

    def gamma(self, dt: float) -> float:
        """gamma of a step of ``dt``: ``mixed_relaxation``, or (dt / tau)^2 (at most 1)."""
        if self.relaxation_time > 0.0:
            return min(1.0, (dt / self.relaxation_time) ** 2)
        return self.relaxation

    def radius(self, lattice: Lattice) -> float:
        return lattice.re_pnd if self.form == "mps" else lattice.kernel_reach

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        if self.form == "mps":
            lat = ctx.lattice
            div = mps_divergence(ctx.position, ctx.velocity, ctx.kind,
                                 *ctx.pairs_within_re(), lat.re_pnd, lat.n0)
        else:
            div = sph_divergence(ctx, operators.DIVERGENCE_FORMULAS[self.form])
        return div + deviation_divergence(ctx, ctx.pnd, self.gamma(ctx.dt))


@SOURCE_TERMS.register
@dataclass(frozen=True)
class HigherOrderSource(SourceTerm):
    """Higher-order source (HS) of Khayyer & Gotoh (2009), Coastal Eng. 56,
    doi:10.1016/j.coastaleng.2008.10.004 (section 9): the PND's exact time derivative,

        lap p = -(rho/(n0 dt)) Dn/Dt,   Dn_i/Dt = -sum_j (r_e/r^3)(r_j - r_i).(u_j - u_i),
        D_i = -(1/n0) Dn_i/Dt = (1/n0) sum_j (r_e/r^3)(r_j - r_i).(u_j - u_i),

    at (r*, u*), over all neighbours within r_e (dummies too, as in n). Under compression
    Dn/Dt > 0 and D < 0, so the pressure rises (section 2's sign check); for u = -c r on
    the lattice D = -c (n0 + N)/n0 with N the number of neighbours within r_e.
    """

    name = "hs"
    description = "higher-order source: -(1/n0) Dn/Dt, Dn/Dt = -sum (r_e/r^3) r_ij.u_ij"
    citation = ("Khayyer & Gotoh 2009, Coastal Eng. 56, doi:10.1016/j.coastaleng.2008.10.004; "
                "equations.md section 9")

    def radius(self, lattice: Lattice) -> float:
        return lattice.re_pnd

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        return pnd_rate_divergence(ctx)[1]


@SOURCE_TERMS.register
@dataclass(frozen=True)
class ErrorCompensatingSource(HigherOrderSource):
    """HS plus the error-compensating source (ECS) of Khayyer & Gotoh (2011), J. Comput.
    Phys. 230, doi:10.1016/j.jcp.2011.01.009, with its dynamic coefficients
    (docs/methods.md):

        lap p = -(rho/(n0 dt)) [(1 + alpha_i) Dn_i/Dt] - beta_i (rho/dt^2)(n_i - n0)/n0,
        alpha_i = |n_i - n0| / n0,   beta_i = |dt (Dn/Dt)_i / n0|,
        D_i = -(1/n0) [(1 + alpha_i) Dn_i/Dt + |Dn_i/Dt| (n_i - n0)/n0],

    everything at the predicted state (n*, Dn/Dt at r*, u*). Both added terms push n
    back toward n0; with n* = n0 everywhere ECS is HS exactly.
    """

    name = "ecs"
    description = "HS plus error compensation: alpha = |n*-n0|/n0, beta = |dt Dn/Dt|/n0"
    citation = ("Khayyer & Gotoh 2011, J. Comput. Phys. 230, doi:10.1016/j.jcp.2011.01.009; "
                "docs/methods.md")

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        rate, hs = pnd_rate_divergence(ctx)
        error = (ctx.pnd - ctx.lattice.n0) / ctx.lattice.n0
        out = hs * (1.0 + np.abs(error)) - np.abs(rate) * error / ctx.lattice.n0
        out[ctx.kind == DUMMY] = 0.0
        return out


@SOURCE_TERMS.register
@dataclass(frozen=True)
class KondoKoshizuka(HigherOrderSource):
    """Three-term source after Kondo & Koshizuka (2011), Int. J. Numer. Meth. Fluids 65:638,
    doi:10.1002/fld.2207 (section 9; the form is a reconstruction, docs/methods.md):

        lap p = (rho/dt^2) [-(n* - n^k)/n0 - alpha (n* - n0)/n0 - beta (n^{k-1} - n0)/n0],
        D_i = -(1/n0) Dn_i/Dt - alpha (n*_i - n0)/(n0 dt) - beta (n^{k-1}_i - n0)/(n0 dt),

    the main term the PND's change over the step, n* - n^k = dt Dn/Dt at (r*, u*) to first
    order in dt (the HS sum), and n^{k-1} the previous step's n*
    (``SourceContext.previous_pnd``). Before the first step there is none (all zeros):
    n* takes its place, so the first step's source is HS - (alpha + beta)(n* - n0)/(n0 dt).
    In a 0.4 s hydrostatic run at 12 mm it was unstable with the defaults (docs/methods.md,
    "Measured").
    """

    name = "kk"
    description = "Dn/Dt plus PND deviations now (alpha) and at the previous step (beta)"
    citation = ("Kondo & Koshizuka 2011, Int. J. Numer. Meth. Fluids 65:638, "
                "doi:10.1002/fld.2207; docs/methods.md")
    alpha: float = option("kk_deviation", 0.01,
                          "alpha of kk: weight of the PND deviation (n* - n0)/n0", "-",
                          ge=0, le=1)
    beta: float = option("kk_previous_deviation", 0.01,
                         "beta of kk: weight of the previous step's PND deviation", "-",
                         ge=0, le=1)

    def divergence(self, ctx: SourceContext) -> np.ndarray:
        previous = ctx.previous_pnd
        if previous is None or not previous.any():  # the first step: no previous n*
            previous = ctx.pnd
        return (pnd_rate_divergence(ctx)[1] + deviation_divergence(ctx, ctx.pnd, self.alpha)
                + deviation_divergence(ctx, previous, self.beta))
