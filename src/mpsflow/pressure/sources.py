"""Registry of PPE source terms (equations.md sections 2, 6 and 9).

A source term returns the velocity divergence D_i (1/s) that the PPE is to
remove; the right-hand side is then b_i = -(rho0/dt) D_i for every scheme
(section 7). For the PND source, D_i is the divergence implied by the PND
deviation, -gamma (n*_i - n0) / (n0 dt), so that b_i = gamma rho0 (n*_i - n0) / (n0 dt^2)
as in Koshizuka & Oka (1996). Writing every scheme as an equivalent
divergence lets probes report one comparable quantity for all of them.

To add a scheme: write a function ``f(ctx: SourceContext) -> np.ndarray`` and
decorate it with ``@register_source(name, reference, description)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import operators
from ..particles import DUMMY


@dataclass(frozen=True)
class SourceContext:
    """Everything a source term may use, evaluated at the predicted state (r*, u*)."""

    position: np.ndarray
    velocity: np.ndarray
    kind: np.ndarray
    density: np.ndarray
    pnd: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    dt: float
    n0: float
    h: float
    alpha: float
    mass: float
    relaxation: float


@dataclass(frozen=True)
class SourceTerm:
    """A named PPE source term with its literature reference."""

    name: str
    description: str
    reference: str
    divergence: Callable[[SourceContext], np.ndarray]


SOURCE_TERMS: dict[str, SourceTerm] = {}


DivergenceFunction = Callable[[SourceContext], np.ndarray]


def register_source(
    name: str, reference: str, description: str
) -> Callable[[DivergenceFunction], DivergenceFunction]:
    """Decorator that adds a source term to :data:`SOURCE_TERMS` under ``name``."""

    def decorate(func: DivergenceFunction) -> DivergenceFunction:
        if name in SOURCE_TERMS:
            raise ValueError(f"source term {name!r} registered twice")
        SOURCE_TERMS[name] = SourceTerm(name, description, reference, func)
        return func

    return decorate


def source_names() -> list[str]:
    """Names of all registered source terms."""
    return sorted(SOURCE_TERMS)


def _sph_divergence(ctx: SourceContext, formula: int) -> np.ndarray:
    return operators.divergence(
        ctx.position, ctx.velocity, ctx.kind, ctx.density, ctx.indptr, ctx.indices,
        ctx.h, ctx.alpha, ctx.mass, formula,
    )


@register_source(
    "bdaf",
    "the paper's eq. 28; equations.md section 6",
    "basic SPH divergence: sum_j (m/rho_j) u_j . grad W_ij",
)
def bdaf(ctx: SourceContext) -> np.ndarray:
    """Basic divergence approximation formula (BDAF)."""
    return _sph_divergence(ctx, operators.BDAF)


@register_source(
    "ddaf",
    "the paper's eq. 32; equations.md section 6",
    "difference SPH divergence: (1/rho_i) sum_j m (u_j - u_i) . grad W_ij",
)
def ddaf(ctx: SourceContext) -> np.ndarray:
    """Difference divergence approximation formula (DDAF)."""
    return _sph_divergence(ctx, operators.DDAF)


@register_source(
    "sdaf",
    "the paper's eq. 36; equations.md section 6",
    "symmetric SPH divergence: rho_i sum_j m (u_i/rho_i^2 + u_j/rho_j^2) . grad W_ij",
)
def sdaf(ctx: SourceContext) -> np.ndarray:
    """Symmetric divergence approximation formula (SDAF)."""
    return _sph_divergence(ctx, operators.SDAF)


@register_source(
    "pnd",
    "Koshizuka & Oka 1996, doi:10.13182/NSE96-A24205; equations.md section 9",
    "PND deviation: lap p = -gamma (rho/dt^2)(n* - n0)/n0 (gamma = numerics.pnd_relaxation)",
)
def pnd_deviation(ctx: SourceContext) -> np.ndarray:
    """Traditional MPS source from the particle-number-density deviation."""
    out = -ctx.relaxation * (ctx.pnd - ctx.n0) / (ctx.n0 * ctx.dt)
    out[ctx.kind == DUMMY] = 0.0
    return out
