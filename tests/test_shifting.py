"""Particle shifting fickian and optimized (issue 24 item 3; docs/surface-and-shifting.md):
the perfect lattice, a disordered lattice, the flat free surface, walls and dummies,
the velocity (a position change only unless corrected), the cap and the configuration."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import L0, RHO0, disordered_points
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow import operators as op
from mpsflow.cases import case_config
from mpsflow.config import PAPER_SCHEME
from mpsflow.methods import SHIFTING_MODELS, Lattice, StepPairs
from mpsflow.neighbors import NeighborList, find_pairs
from mpsflow.particles import DUMMY, FLUID, WALL
from mpsflow.simulation import Simulation

LATTICE = Lattice(dim=2, l0=L0, rho0=RHO0, h=1.3 * L0, re_pnd=2.1 * L0, re_lap=4.0 * L0)
MODELS = ("fickian", "optimized")
SHAPE = (24, 24)
DT = 1e-3


def model(name: str, **options: object):
    """The registered shifting model ``name`` with its default options but ``options``."""
    cls = SHIFTING_MODELS[name]
    values = {opt.key: opt.default for _, opt in cls.options()} | options
    return cls.from_settings(values, L0, LATTICE.h)


def shifted(name: str, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
            surface: np.ndarray | None = None, dt: float = DT, **options: object
            ) -> tuple[np.ndarray, np.ndarray]:
    """(r, u) after one shift of copies of ``position`` and ``velocity``; ``surface``
    defaults to the PND test's flags."""
    nlist = NeighborList.build(position, 2.7 * L0, 0.0)
    step = StepPairs(find_pairs(position, LATTICE.kernel_reach),
                     find_pairs(position, LATTICE.re_pnd), nlist)
    if surface is None:
        surface = (kind != DUMMY) & (op.pnd(position, kind, *step.pnd, LATTICE.re_pnd)
                                     < 0.97 * LATTICE.n0)
    r, u = position.copy(), velocity.copy()
    model(name, **options).shift(r, u, kind, surface, step, LATTICE, dt)
    return r, u


def grid(shape: tuple[int, int]) -> np.ndarray:
    """Integer lattice coordinates of the particles of :func:`disordered_points`."""
    g = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1)
    return g.reshape(-1, len(shape))


def depth(shape: tuple[int, int]) -> np.ndarray:
    """Lattice rows between each particle of a free block and its nearest edge."""
    g = grid(shape)
    return np.minimum(g, np.array(shape) - 1 - g).min(axis=1)


def block(jitter: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A free fluid block moving at 1 m/s along x: (r, u, kind)."""
    pos = disordered_points(np.random.default_rng(seed), SHAPE, jitter)
    vel = np.zeros_like(pos)
    vel[:, 0] = 1.0
    return pos, vel, np.full(len(pos), FLUID, dtype=np.int8)


def test_the_concentration_is_uniform_on_the_lattice_interior() -> None:
    pos, _, kind = block(0.0)
    conc = op.sph_density(pos, kind, *find_pairs(pos, 2.7 * L0), LATTICE.h, LATTICE.alpha,
                          LATTICE.volume, True)
    inner = conc[depth(SHAPE) >= 3]
    assert np.ptp(inner) < 1e-12 and inner[0] == pytest.approx(1.0, abs=0.06)
    assert conc[depth(SHAPE) == 0].max() < 0.8 * inner[0]


@pytest.mark.parametrize("name", MODELS)
def test_no_displacement_on_a_perfect_lattice_interior_or_at_rest(name: str) -> None:
    pos, vel, kind = block(0.0)
    r, u = shifted(name, pos, vel, kind)
    assert np.abs(r - pos)[depth(SHAPE) >= 3].max() < 1e-12 * L0
    np.testing.assert_array_equal(u, vel)
    pos, vel, kind = block(0.2)
    r, _ = shifted(name, pos, np.zeros_like(vel), kind)  # D = A h |u| dt = 0
    np.testing.assert_array_equal(r, pos)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), jitter=st.floats(0.1, 0.2))
def test_one_shift_evens_a_disordered_lattice(seed: int, jitter: float) -> None:
    # measured: std(n*) / n0 over the interior falls 2-10 % in one shift (u = 1 m/s,
    # dt = 2 ms: D = 5.2e-5 m^2, shifts up to 0.15 l0)
    pos, vel, kind = block(jitter, seed)
    inner = depth(SHAPE) >= 3
    for name in MODELS:
        r, _ = shifted(name, pos, vel, kind, dt=2e-3)
        before = op.pnd(pos, kind, *find_pairs(pos, LATTICE.re_pnd), LATTICE.re_pnd)
        after = op.pnd(r, kind, *find_pairs(r, LATTICE.re_pnd), LATTICE.re_pnd)
        assert after[inner].std() < before[inner].std()


@pytest.mark.parametrize("name", MODELS)
def test_no_normal_displacement_at_a_flat_free_surface(name: str) -> None:
    # on the lattice, grad C at the top rows is vertical: without the surface treatment
    # they would move out of the fluid by 0.1 l0; with it not at all
    pos, vel, kind = block(0.0)
    g = grid(SHAPE)
    middle = (g[:, 0] >= 6) & (g[:, 0] <= SHAPE[0] - 7) & (g[:, 1] >= SHAPE[1] - 3)
    r, _ = shifted(name, pos, vel, kind)
    assert np.abs(r - pos)[middle].max() < 1e-12 * L0
    r, _ = shifted(name, pos, vel, kind, surface=np.zeros(len(pos), bool))
    top = middle & (g[:, 1] == SHAPE[1] - 1)
    assert (r - pos)[top, 1].min() > 0.05 * L0


@pytest.mark.parametrize("name", MODELS)
def test_the_shift_at_a_disordered_surface_is_tangential(name: str) -> None:
    # the top rows move along the surface (x) much more than across it
    pos, vel, kind = block(0.15, seed=3)
    g = grid(SHAPE)
    top = (g[:, 0] >= 6) & (g[:, 0] <= SHAPE[0] - 7) & (g[:, 1] == SHAPE[1] - 1)
    r, _ = shifted(name, pos, vel, kind)
    free, _ = shifted(name, pos, vel, kind, surface=np.zeros(len(pos), bool))
    assert np.abs(r - pos)[top, 1].mean() < 0.5 * np.abs(free - pos)[top, 1].mean()


@pytest.mark.parametrize("name", MODELS)
def test_walls_and_dummies_never_move(name: str) -> None:
    pos = disordered_points(np.random.default_rng(5), (20, 14), 0.15)
    row = grid((20, 14))[:, 1]
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    vel = np.ones_like(pos)  # even with a velocity, only fluid moves
    r, u = shifted(name, pos, vel, kind, shifting_velocity_correction=True, dt=2e-3)
    np.testing.assert_array_equal(r[kind != FLUID], pos[kind != FLUID])
    np.testing.assert_array_equal(u[kind != FLUID], vel[kind != FLUID])
    assert np.abs(r - pos)[kind == FLUID].max() > 0.01 * L0


@pytest.mark.parametrize("name", MODELS)
def test_the_shift_changes_no_velocity_unless_corrected(name: str) -> None:
    # a shear u = (a y, 0): the Taylor correction adds (delta r . grad) u = (a dr_y, 0)
    pos, _, kind = block(0.15, seed=7)
    a = 50.0
    vel = np.column_stack([1.0 + a * pos[:, 1], np.zeros(len(pos))])
    r, u = shifted(name, pos, vel, kind)
    np.testing.assert_array_equal(u, vel)  # a position change only
    rc, uc = shifted(name, pos, vel, kind, shifting_velocity_correction=True)
    np.testing.assert_array_equal(rc, r)
    inner = depth(SHAPE) >= 3
    du, dy = (uc - vel)[inner, 0], (rc - pos)[inner, 1]
    assert np.abs((uc - vel)[:, 1]).max() < 1e-12
    assert np.sum(du * a * dy) / np.sum((a * dy) ** 2) == pytest.approx(1.0, abs=0.15)


@pytest.mark.parametrize("name", MODELS)
def test_the_displacement_is_capped(name: str) -> None:
    pos, vel, kind = block(0.2)
    r, _ = shifted(name, pos, vel, kind, dt=0.1, shifting_max=0.1)  # in l0
    length = np.linalg.norm(r - pos, axis=1)
    assert length.max() <= 0.1 * L0 * (1 + 1e-12)
    assert length.max() >= 0.1 * L0 * (1 - 1e-12)


def test_shifting_is_on_by_default_off_in_the_papers_scheme_and_configurable() -> None:
    base = {"particles.spacing": 0.02, "time.dt_fixed": 5e-4}
    assert Simulation(case_config("hydrostatic", base)).scheme.shifting.name == "optimized"
    paper = Simulation(case_config("hydrostatic", base | PAPER_SCHEME))
    assert paper.scheme.shifting.name == "none"
    sim = Simulation(case_config("hydrostatic", base | {
        "numerics.shifting": "fickian", "numerics.shifting_coefficient": 1.5,
        "numerics.shifting_max": 0.1, "numerics.shifting_tensile": 0.0,
        "numerics.shifting_tensile_exponent": 2}))
    shifting = sim.scheme.shifting
    assert (shifting.coefficient, shifting.tensile, shifting.exponent) == (1.5, 0.0, 2)
    assert shifting.max_shift == pytest.approx(0.1 * 0.02)
    assert sim.scheme.near_radius >= sim.scheme.lattice.kernel_reach


@pytest.mark.parametrize("name", MODELS)
def test_a_column_at_rest_with_shifting(name: str) -> None:
    # a few steps of the hydrostatic tank: the fluid stays in the tank and finite
    sim = Simulation(case_config("hydrostatic", {"particles.spacing": 0.02,
                                                 "time.dt_fixed": 5e-4,
                                                 "numerics.shifting": name}))
    start = sim.state.position[np.argsort(sim.state.ids)]
    for _ in range(20):
        sim.step()
    state = sim.state
    assert np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.pressure))
    order = np.argsort(state.ids)  # the run may sort the particles
    moved = np.linalg.norm(state.position[order] - start, axis=1)[state.kind[order] == FLUID]
    assert moved.max() < 0.5 * 0.02
