"""The semi-implicit MPS time step (equations.md section 8).

One call of :func:`advance` moves a :class:`~mpsflow.particles.ParticleState`
from t^n to t^{n+1}:

1. neighbour list (rebuilt only when particles moved more than skin/2);
2. explicit step: u* = u^n + dt (g + nu lap u^n), r* = r^n + dt u* (fluid);
3. collision model on fluid-fluid and fluid-wall pairs (optional);
4. the pairs within the kernel's reach and within r_e at r*, filtered from the
   neighbour list; particle number density n* and free-surface flags n* < beta n0;
5. density rho* (summation, constant or PND-based) and the source term;
6. PPE assembly and solve, warm-started from p^n, then p < 0 clipped to 0;
7. pressure-gradient correction u^{n+1} = u* - dt/rho0 grad p,
   r^{n+1} = r* - dt^2/rho0 grad p.

The function never reads configuration files or writes output; its inputs are
the state, the neighbour list and a :class:`Scheme` of derived constants.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from . import operators
from .compiled import PARALLEL
from .kernels import QUADRATIC_SUPPORT, quadratic_alpha
from .neighbors import NeighborList, filter_pairs_multi
from .particles import DUMMY, FLUID, ParticleState
from .pressure import SOURCE_TERMS, PPESolver, SourceContext, assemble_ppe

DENSITY_MODELS: tuple[str, ...] = ("summation", "constant", "pnd")
GRADIENTS: tuple[str, ...] = ("mps", "sph")

#: Phases of a step, in order, as reported by :class:`PhaseTimer`.
PHASES: tuple[str, ...] = (
    "neighbours",
    "explicit",
    "collision",
    "pnd_surface",
    "source",
    "assembly",
    "solve",
    "correction",
)


@dataclass(frozen=True)
class Scheme:
    """Every constant a time step needs, with lengths in metres (derived from l0)."""

    dim: int
    l0: float
    rho0: float
    gravity: tuple[float, ...]
    viscosity: float
    source: str
    laplacian: str
    density_model: str
    gradient: str
    h: float
    eta: float
    re_pnd: float
    re_lap: float
    beta: float
    collision: bool
    collision_distance: float
    restitution: float
    compressibility: float
    relaxation: float
    clip_negative_pressure: bool
    skin: float
    solver: str = "cg"
    preconditioner: str = "jacobi"
    rtol: float = 1e-8
    max_iterations: int = 2000
    # derived constants, filled in __post_init__
    alpha: float = field(init=False)
    mass: float = field(init=False)
    volume: float = field(init=False)
    n0: float = field(init=False)
    n0_lap: float = field(init=False)
    lambda_lap: float = field(init=False)

    def __post_init__(self) -> None:
        if self.source not in SOURCE_TERMS:
            raise ValueError(f"unknown source {self.source!r}; allowed: {', '.join(SOURCE_TERMS)}")
        if self.density_model not in DENSITY_MODELS:
            raise ValueError(f"unknown density model {self.density_model!r}")
        if self.gradient not in GRADIENTS:
            raise ValueError(f"unknown gradient {self.gradient!r}")
        set_ = object.__setattr__
        set_(self, "alpha", quadratic_alpha(self.h, self.dim))
        set_(self, "volume", self.l0**self.dim)
        set_(self, "mass", self.rho0 * self.l0**self.dim)
        set_(self, "n0", operators.lattice_constants(self.l0, self.re_pnd, self.dim)[0])
        n0_lap, lam = operators.lattice_constants(self.l0, self.re_lap, self.dim)
        set_(self, "n0_lap", n0_lap)
        set_(self, "lambda_lap", lam)

    @property
    def near_radius(self) -> float:
        """Reach of the kernel operators, PND, gradient and collision: max(2h, r_e, collision)."""
        return max(QUADRATIC_SUPPORT * self.h, self.re_pnd, self.collision_distance)

    @property
    def ppe_radius(self) -> float:
        """Reach of the PPE Laplacian: 2h (SPH) or the MPS Laplacian's r_e."""
        return QUADRATIC_SUPPORT * self.h if self.laplacian == "sph" else self.re_lap

    @property
    def radius(self) -> float:
        """Largest radius any operator of this scheme uses (the neighbour-search radius).

        The MPS Laplacian's r_e counts only when it is used (viscosity or PPE).
        """
        radius = max(self.near_radius, self.ppe_radius)
        return max(radius, self.re_lap) if self.viscosity > 0.0 else radius

    @property
    def sub_radii(self) -> tuple[float, ...]:
        """Radii of the neighbour sub-lists worth keeping (shorter than :attr:`radius`).

        The collision model gets its own list: its reach (0.5 l0 by default) holds a
        few pairs per particle against some 25 within the kernel's reach.
        """
        radii = {self.near_radius, self.ppe_radius}
        if self.collision:
            radii.add(self.collision_distance)
        return tuple(sorted(r for r in radii if r < self.radius))


class PhaseTimer:
    """Accumulates wall time per phase of the time step."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the body of a ``with`` block under ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start

    def total(self) -> float:
        """Sum over all phases (s)."""
        return float(sum(self.seconds.values()))


@dataclass
class StepInfo:
    """Diagnostics of one time step."""

    dt: float
    iterations: int
    residual: float
    converged: bool
    unknowns: int
    surface: int
    isolated: int
    collisions: int
    rebuilt: bool


@njit(cache=True, parallel=PARALLEL)
def _predict(position, velocity, kind, viscous, gravity, viscosity, dt):
    """Explicit step (section 8, step 2) in one pass: u* = u + dt (g + nu lap u) for fluid
    particles, u* = u for the others, and r* = r + dt u* for all (new arrays)."""
    n, d = position.shape
    u_star = np.empty((n, d))
    r_star = np.empty((n, d))
    for i in prange(n):
        for k in range(d):
            acc = gravity[k] + viscosity * viscous[i, k] if kind[i] == FLUID else 0.0
            u_star[i, k] = velocity[i, k] + dt * acc
            r_star[i, k] = position[i, k] + dt * u_star[i, k]
    return u_star, r_star


@njit(cache=True, parallel=PARALLEL)
def _solve_inputs(rows, surface, rhs, pressure):  # noqa: ANN001, ANN202
    """The PPE's right-hand side and warm start on its unknowns ``rows`` (section 8,
    step 4): the source term and the last pressure, 0 on surface rows (p = 0 there).

    One compiled pass instead of numpy's fancy indexing and two ``where`` (87 us at 20k
    particles); the same values."""
    m = rows.shape[0]
    b = np.empty(m)
    x0 = np.empty(m)
    for k in prange(m):
        i = rows[k]
        b[k] = 0.0 if surface[i] else rhs[i]
        x0[k] = 0.0 if surface[i] else pressure[i]
    return b, x0


@njit(cache=True, parallel=PARALLEL)
def _pressure_field(rows, x, n, clip_negative):  # noqa: ANN001, ANN202
    """Pressure of all ``n`` particles from the PPE solution ``x`` on ``rows``: 0 elsewhere
    and, with ``clip_negative``, 0 where negative (a NaN stays NaN, as with
    ``np.maximum``, so the health check sees it)."""
    pressure = np.zeros(n)
    for k in prange(rows.shape[0]):  # rows are distinct: no two writes meet
        v = x[k]
        pressure[rows[k]] = 0.0 if clip_negative and v < 0.0 else v
    return pressure


@njit(cache=True, parallel=PARALLEL)
def _correct(velocity, position, grad, velocity_factor, position_factor):  # noqa: ANN001, ANN202
    """u -= velocity_factor grad p and r -= position_factor grad p in place (section 8,
    step 5; the factors dt / rho0 and dt^2 / rho0): one pass, no temporaries."""
    n, d = grad.shape
    for i in prange(n):
        for k in range(d):
            velocity[i, k] -= velocity_factor * grad[i, k]
            position[i, k] -= position_factor * grad[i, k]


def step_pairs(position: np.ndarray, nlist: NeighborList, scheme: Scheme
               ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The pairs closer than the kernel's reach 2h and closer than the PND's r_e at
    ``position``, filtered from the Verlet list for this step.

    The Verlet list holds every pair within reach + skin; once the particles are out of
    their initial lattice a third of that list lies beyond the reach, at unpredictable
    places, and every operator loop paid for a mispredicted cut-off test there
    (measured in a flowing dam break). Exact lists cost one filtering pass per step.
    """
    kernel_reach = QUADRATIC_SUPPORT * scheme.h
    radii = tuple(dict.fromkeys((kernel_reach, scheme.re_pnd)))  # one list if they are equal
    lists = filter_pairs_multi(position, *nlist.pairs(max(radii)), radii)
    return lists[0], lists[-1]


def density_field(state_kind: np.ndarray, position: np.ndarray, pnd: np.ndarray,
                  kernel_pairs: tuple[np.ndarray, np.ndarray], scheme: Scheme) -> np.ndarray:
    """Density rho_i entering the SPH sums (section 15): summation, constant rho0 or rho0 n_i/n0.

    ``kernel_pairs`` holds (at least) every pair within the kernel's reach 2h.
    """
    if scheme.density_model == "summation":
        indptr, indices = kernel_pairs
        rho = operators.sph_density(position, state_kind, indptr, indices,
                                    scheme.h, scheme.alpha, scheme.mass)
    elif scheme.density_model == "pnd":
        rho = scheme.rho0 * pnd / scheme.n0
    else:
        rho = np.full(position.shape[0], scheme.rho0)
    rho[state_kind == DUMMY] = scheme.rho0
    return rho


def make_solver(scheme: Scheme) -> PPESolver:
    """The PPE solver of ``scheme`` (keeps an AMG hierarchy between steps)."""
    return PPESolver(scheme.solver, scheme.preconditioner, scheme.rtol, scheme.max_iterations)


def advance(state: ParticleState, nlist: NeighborList, scheme: Scheme, dt: float,
            timer: PhaseTimer | None = None, solver: PPESolver | None = None) -> StepInfo:
    """Advance ``state`` by one semi-implicit step of size ``dt`` (section 8), in place.

    The state's arrays are replaced by new ones, never written into: a snapshot holding
    the old arrays (:class:`~mpsflow.checkpoint.Snapshot`) keeps the state before the
    step. ``solver`` carries the preconditioner between steps; a fresh one is used if
    omitted.
    """
    timer = timer or PhaseTimer()
    solver = solver or make_solver(scheme)
    kind = state.kind
    with timer.phase("neighbours"):
        rebuilt = nlist.update(state.position)
    with timer.phase("explicit"):
        viscous = (operators.mps_laplacian(
            state.position, state.velocity, kind, *nlist.pairs(scheme.re_lap),
            scheme.re_lap, scheme.n0_lap, scheme.lambda_lap) if scheme.viscosity > 0.0
            else np.zeros_like(state.velocity))
        velocity, position = _predict(state.position, state.velocity, kind, viscous,
                                      np.asarray(scheme.gravity, dtype=float),
                                      scheme.viscosity, dt)
    with timer.phase("neighbours"):
        rebuilt = nlist.update(position) or rebuilt
    collisions = 0
    if scheme.collision:
        with timer.phase("collision"):
            collisions = int(operators.collision(
                position, velocity, kind, *nlist.pairs(scheme.collision_distance),
                scheme.collision_distance, scheme.restitution, dt))
    with timer.phase("neighbours"):
        rebuilt = nlist.update(position) or rebuilt
        kernel_pairs, pnd_pairs = step_pairs(position, nlist, scheme)
    with timer.phase("pnd_surface"):
        n_star = operators.pnd(position, kind, *pnd_pairs, scheme.re_pnd)
        surface = (kind != DUMMY) & (n_star < scheme.beta * scheme.n0)
    with timer.phase("source"):
        rho = density_field(kind, position, n_star, kernel_pairs, scheme)
        ctx = SourceContext(position, velocity, kind, rho, n_star, *kernel_pairs, dt,
                            scheme.n0, scheme.h, scheme.alpha, scheme.mass, scheme.relaxation)
        div = SOURCE_TERMS[scheme.source].divergence(ctx)
        rhs = -(scheme.rho0 / dt) * div
    with timer.phase("assembly"):
        system = assemble_ppe(
            position, kind, surface,
            *(kernel_pairs if scheme.laplacian == "sph" else nlist.pairs(scheme.re_lap)),
            laplacian=scheme.laplacian,
            h=scheme.h, alpha=scheme.alpha, eta=scheme.eta, volume=scheme.volume,
            re_lap=scheme.re_lap, n0_lap=scheme.n0_lap, lambda_lap=scheme.lambda_lap,
            compressibility_diagonal=scheme.compressibility * scheme.rho0 / dt**2,
            surface_rows=scheme.preconditioner == "amg")
    with timer.phase("solve"):
        b, x0 = _solve_inputs(system.rows, surface, rhs, state.pressure)
        result = solver.solve(system.csr, b, x0)
        pressure = _pressure_field(system.rows, result.x, state.n,
                                   scheme.clip_negative_pressure)
    with timer.phase("correction"):
        if scheme.gradient == "mps":
            grad = operators.mps_gradient(position, pressure, kind, *pnd_pairs,
                                          scheme.re_pnd, scheme.n0)
        else:
            grad = operators.sph_gradient(position, pressure, kind, rho, *kernel_pairs,
                                          scheme.h, scheme.alpha, scheme.mass,
                                          operators.GRADIENT_SYMMETRIC)
        _correct(velocity, position, grad, dt / scheme.rho0, dt * dt / scheme.rho0)
    state.position, state.velocity, state.pressure = position, velocity, pressure
    state.pnd, state.density, state.divergence, state.source = n_star, rho, div, rhs
    state.surface = surface
    return StepInfo(dt, result.iterations, result.residual, result.converged,
                    system.inner, int(np.count_nonzero(surface)), system.isolated,
                    collisions, rebuilt)

