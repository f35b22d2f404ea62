"""The modern PPE source terms mixed, hs, ecs and kk (issue 24; docs/methods.md) and the
kernels of mpsflow.pnd_rate: physics on lattices, their relations to each other, and
their configuration."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import L0, RHO0, disordered_points
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow import operators as op
from mpsflow.cases import case_config
from mpsflow.cli import main
from mpsflow.config import ConfigError
from mpsflow.methods import SOURCE_TERMS, Lattice, SourceContext
from mpsflow.methods.sources import PNDDeviation
from mpsflow.neighbors import find_pairs
from mpsflow.particles import DUMMY, FLUID, WALL
from mpsflow.pnd_rate import mps_divergence, pnd_rate
from mpsflow.simulation import Simulation

H = 1.3 * L0
DT = 1e-3
LATTICE = Lattice(dim=2, l0=L0, rho0=RHO0, h=H, re_pnd=2.1 * L0, re_lap=4.0 * L0)
NEW_SOURCES = ("mixed", "hs", "ecs", "kk")
FORMS = ("bdaf", "ddaf", "sdaf", "mps")
SHAPE = (21, 21)


def source(name: str, **options: object):
    """The registered source ``name``, its options the defaults but for ``options``
    (by configuration key)."""
    cls = SOURCE_TERMS[name]
    values = {opt.key: opt.default for _, opt in cls.options()} | options
    return cls.from_settings(values, L0, H)


def context(position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
            previous_pnd: np.ndarray | None = None) -> SourceContext:
    """The source context of a particle set, as the step builds it: summation density,
    n*, pairs covering 2h and r_e (each operator applies its own radius)."""
    pairs = find_pairs(position, 2.7 * L0)
    rho = op.sph_density(position, kind, *pairs, H, LATTICE.alpha, LATTICE.mass, False)
    rho[kind == DUMMY] = RHO0
    n = op.pnd(position, kind, *pairs, LATTICE.re_pnd)
    return SourceContext(position, velocity, kind, rho, n, pairs, DT, LATTICE,
                         pnd_pairs=pairs, previous_pnd=previous_pnd)


def lattice_block(shape: tuple[int, int] = SHAPE) -> np.ndarray:
    return disordered_points(np.random.default_rng(0), shape, 0.0)


def interior(position: np.ndarray, margin: float = 2.7 * L0) -> np.ndarray:
    """Particles whose every neighbour within ``margin`` lies on the block's lattice."""
    lo, hi = position.min(axis=0), position.max(axis=0)
    return np.all((position >= lo + margin - 1e-12) & (position <= hi - margin + 1e-12), axis=1)


def neighbour_count(re: float) -> int:
    """N: lattice neighbours closer than r_e."""
    m = int(np.ceil(re / L0))
    return sum(1 for o in itertools.product(range(-m, m + 1), repeat=2)
               if 0.0 < L0 * np.hypot(*o) < re)


def all_sources() -> list:
    """Every new source, mixed with each divergence form."""
    return ([source("mixed", mixed_divergence=form) for form in FORMS]
            + [source(name) for name in ("hs", "ecs", "kk")])


def test_a_tank_at_rest_gives_no_source() -> None:
    # 2 dummy rows, 2 wall rows, fluid above, everything at rest on the lattice: n* = n0
    # wherever the support is full (walls included: dummies fill theirs), so every
    # source is 0 there; the dummies' rows are 0 everywhere
    pos = lattice_block((21, 16))
    row = np.rint(pos[:, 1] / L0)
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    ctx = context(pos, np.zeros_like(pos), kind)
    full = interior(pos, 2.7 * L0) | ((kind == WALL) & interior(pos, 0.0)
                                      & (np.abs(pos[:, 0] - 10 * L0) < 7.5 * L0))
    assert np.any(full & (kind == WALL)) and np.allclose(ctx.pnd[full], LATTICE.n0, rtol=1e-13)
    for term in all_sources():
        d = term.divergence(ctx)
        assert np.all(d[kind == DUMMY] == 0.0), term.name
        np.testing.assert_allclose(d[full], 0.0, atol=1e-9, err_msg=term.name)


def test_uniform_compression_has_the_analytic_sign_and_value() -> None:
    # u = -c r: every pair closes at the rate c r_ij. Interior values, exact:
    # MPS divergence (d/n0) sum w (-c) = -d c; HS (1/n0) sum (r_e/r^3)(-c r^2) = -c (n0 + N)/n0
    c = 0.5
    pos = lattice_block()
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    ctx = context(pos, -c * (pos - pos.mean(axis=0)), kind)
    inner = interior(pos)
    hs_value = -c * (LATTICE.n0 + neighbour_count(LATTICE.re_pnd)) / LATTICE.n0
    mps = source("mixed", mixed_divergence="mps", mixed_relaxation=0.0).divergence(ctx)
    np.testing.assert_allclose(mps[inner], -2.0 * c, rtol=1e-12)
    for name in ("hs", "ecs", "kk"):  # n* = n0 in the interior: ecs and kk are hs there
        np.testing.assert_allclose(source(name).divergence(ctx)[inner], hs_value, rtol=1e-12)
    for form in ("bdaf", "ddaf", "sdaf"):  # SPH forms: -2c times the correction tensor's trace
        d = source("mixed", mixed_divergence=form).divergence(ctx)[inner]
        assert np.all(d < -1.9 * c) and np.all(d > -2.2 * c), form


def test_hs_is_the_time_derivative_of_the_pnd() -> None:
    # -n0 D^HS = Dn/Dt: the central difference of n along the velocities, on a disordered
    # tank with dummies and walls (every kind counts in n)
    rng = np.random.default_rng(3)
    pos = disordered_points(rng, (16, 12), 0.2)
    row = np.rint(pos[:, 1] / L0)
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    vel = rng.normal(0.0, 0.2, pos.shape)
    vel[kind != FLUID] = 0.0
    pairs = find_pairs(pos, 2.7 * L0)
    eps = 1e-7
    ahead = op.pnd(pos + eps * vel, kind, *pairs, LATTICE.re_pnd)
    behind = op.pnd(pos - eps * vel, kind, *pairs, LATTICE.re_pnd)
    rate = pnd_rate(pos, vel, kind, *pairs, LATTICE.re_pnd)
    scale = np.abs(rate).max()
    assert scale > 1.0
    np.testing.assert_allclose(rate, (ahead - behind) / (2 * eps), atol=1e-6 * scale)
    hs = source("hs").divergence(context(pos, vel, kind))
    np.testing.assert_allclose(hs, -rate / LATTICE.n0, rtol=1e-15)
    assert np.all(rate[kind == DUMMY] == 0.0)


def test_mixed_is_its_divergence_plus_exactly_the_pnd_term() -> None:
    rng = np.random.default_rng(5)
    pos = disordered_points(rng, (14, 14), 0.25)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    ctx = context(pos, rng.normal(0.0, 0.1, pos.shape), kind)
    pnd_term = PNDDeviation(relaxation=0.05).divergence(ctx)
    for form in FORMS:
        alone = source("mixed", mixed_divergence=form, mixed_relaxation=0.0,
                       mixed_relaxation_time=0.0).divergence(ctx)
        if form == "mps":
            reference = mps_divergence(pos, ctx.velocity, kind, *ctx.kernel_pairs,
                                       LATTICE.re_pnd, LATTICE.n0)
        else:
            reference = SOURCE_TERMS[form]().divergence(ctx)
        np.testing.assert_array_equal(alone, reference)
        mixed = source("mixed", mixed_divergence=form, mixed_relaxation=0.05,
                       mixed_relaxation_time=0.0).divergence(ctx)
        np.testing.assert_allclose(mixed - alone, pnd_term, rtol=1e-9,
                                   atol=1e-12 * np.abs(pnd_term).max())


def test_a_relaxation_time_makes_the_pnd_terms_pressure_independent_of_dt() -> None:
    # gamma = (dt / tau)^2: the PND term's right-hand side rho0 / dt x its divergence is the
    # same at every dt, and equals the per-step gamma that (dt / tau)^2 gives at one dt
    rng = np.random.default_rng(7)
    pos = disordered_points(rng, (14, 14), 0.25)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    ctx = context(pos, rng.normal(0.0, 0.1, pos.shape), kind)
    tau = 0.4  # s/m, times l0
    term = source("mixed", mixed_relaxation_time=tau)
    rhs = []
    for dt in (DT, 4.0 * DT):
        c = dataclasses.replace(ctx, dt=dt)
        pnd_part = term.divergence(c) - source("mixed", mixed_relaxation=0.0,
                                      mixed_relaxation_time=0.0).divergence(c)
        rhs.append(pnd_part / dt)
        gamma = (dt / (tau * L0)) ** 2
        assert term.gamma(dt) == pytest.approx(gamma, rel=1e-14)
        per_step = source("mixed", mixed_relaxation=gamma,
                          mixed_relaxation_time=0.0).divergence(c)
        np.testing.assert_allclose(term.divergence(c), per_step, rtol=1e-12, atol=0)
    assert np.abs(rhs[0]).max() > 0.0
    np.testing.assert_allclose(rhs[0], rhs[1], rtol=1e-9, atol=1e-12 * np.abs(rhs[0]).max())
    assert source("mixed", mixed_relaxation_time=1e-9).gamma(DT) == 1.0  # capped


def test_ecs_compensates_the_pnd_error_and_is_hs_without_one() -> None:
    rng = np.random.default_rng(8)
    pos = disordered_points(rng, (14, 14), 0.25)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    ctx = context(pos, rng.normal(0.0, 0.1, pos.shape), kind)
    hs, ecs = source("hs"), source("ecs")
    exact = dataclasses.replace(ctx, pnd=np.full(pos.shape[0], LATTICE.n0))
    np.testing.assert_array_equal(ecs.divergence(exact), hs.divergence(exact))
    # compressed (n* > n0) and still closing (Dn/Dt > 0): ECS asks for more pressure
    d_hs, d_ecs = hs.divergence(ctx), ecs.divergence(ctx)
    closing = (ctx.pnd > 1.01 * LATTICE.n0) & (d_hs < 0.0)
    assert np.count_nonzero(closing) > 5
    assert np.all(d_ecs[closing] < d_hs[closing])


def test_kk_adds_the_deviations_now_and_at_the_previous_step() -> None:
    rng = np.random.default_rng(9)
    pos = disordered_points(rng, (14, 14), 0.25)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    ctx = context(pos, rng.normal(0.0, 0.1, pos.shape), kind)
    kk = source("kk", kk_deviation=0.02, kk_previous_deviation=0.03)
    hs = source("hs").divergence(ctx)
    now = PNDDeviation(relaxation=0.02).divergence(ctx)
    # first step: no previous n* (None, or the state's zeros) -> n* stands in for it
    first = kk.divergence(ctx)
    np.testing.assert_array_equal(
        kk.divergence(dataclasses.replace(ctx, previous_pnd=np.zeros(pos.shape[0]))), first)
    np.testing.assert_allclose(first, hs + now + PNDDeviation(relaxation=0.03).divergence(ctx),
                               rtol=1e-12, atol=1e-12)
    previous = ctx.pnd * rng.uniform(0.95, 1.05, pos.shape[0])
    later = kk.divergence(dataclasses.replace(ctx, previous_pnd=previous))
    then = PNDDeviation(relaxation=0.03).divergence(dataclasses.replace(ctx, pnd=previous))
    np.testing.assert_allclose(later, hs + now + then, rtol=1e-12, atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       shift=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)))
def test_a_uniform_velocity_changes_no_difference_form(seed: int, shift: tuple) -> None:
    # Galilean invariance: hs, ecs, kk, the MPS divergence and DDAF are built on u_j - u_i
    # (the PND terms do not read u), so a uniform velocity added to all particles leaves
    # D unchanged (BDAF and SDAF read u_j and u_i themselves: not difference forms)
    rng = np.random.default_rng(seed)
    pos = disordered_points(rng, (10, 10), 0.3)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    vel = rng.normal(0.0, 0.2, pos.shape)
    ctx = context(pos, vel, kind, previous_pnd=None)
    moved = dataclasses.replace(ctx, velocity=vel + np.asarray(shift))
    terms = [source("mixed", mixed_divergence=form) for form in ("ddaf", "mps")]
    for term in [*terms, source("hs"), source("ecs"), source("kk"), SOURCE_TERMS["ddaf"]()]:
        np.testing.assert_allclose(term.divergence(moved), term.divergence(ctx), rtol=0,
                                   atol=1e-10 / L0, err_msg=term.name)


def test_sources_are_configured_listed_and_refused_in_one_line() -> None:
    for name in NEW_SOURCES:
        config = case_config("hydrostatic", {"numerics.source": name})
        assert config.numerics.source == name
    sim = Simulation(case_config("hydrostatic", {
        "particles.spacing": 0.02, "numerics.source": "mixed",
        "numerics.mixed_divergence": "mps", "numerics.mixed_relaxation": 0.03,
        "numerics.mixed_relaxation_time": 0.0}))
    term = sim.scheme.source
    assert (term.name, term.form, term.relaxation) == ("mixed", "mps", 0.03)
    assert term.gamma(1e-4) == 0.03
    # a fixed gamma beside the relaxation time (default 0.4) would do nothing: refused
    with pytest.raises(ConfigError) as err:
        case_config("hydrostatic", {"numerics.mixed_relaxation": 0.03})
    assert str(err.value) == (
        "numerics.mixed_relaxation = 0.03 has no effect while numerics.mixed_relaxation_time = "
        "0.4 > 0; set numerics.mixed_relaxation_time = 0 to use it")
    sim = Simulation(case_config("hydrostatic", {
        "particles.spacing": 0.02, "numerics.source": "kk", "numerics.kk_deviation": 0.05}))
    assert (sim.scheme.source.alpha, sim.scheme.source.beta) == (0.05, 0.01)
    for key, value, message in [
            ("mixed_divergence", "xdaf", "Input should be 'bdaf', 'ddaf', 'sdaf' or 'mps'"),
            ("mixed_divergence", 1.0, "Input should be 'bdaf', 'ddaf', 'sdaf' or 'mps'"),
            ("mixed_relaxation", 1.5, "Input should be less than or equal to 1"),
            ("kk_deviation", -0.1, "Input should be greater than or equal to 0"),
            ("kk_previous_deviation", float("nan"), "Input should be a finite number")]:
        with pytest.raises(ConfigError) as err:
            case_config("hydrostatic", {f"numerics.{key}": value})
        assert str(err.value) == f"numerics.{key} = {value!r}: {message}"
    runner = CliRunner()
    shown = runner.invoke(main, ["show-config", "hydrostatic", "--set", "numerics.source=hs",
                                 "--set", "numerics.mixed_divergence=sdaf"])
    assert shown.exit_code == 0
    assert 'source = "hs"' in shown.output and 'mixed_divergence = "sdaf"' in shown.output
    refused = runner.invoke(main, ["show-config", "hydrostatic", "--set",
                                   "numerics.mixed_divergence=mpss"])
    assert refused.exit_code != 0
    assert ("numerics.mixed_divergence = 'mpss': Input should be 'bdaf', 'ddaf', 'sdaf' or "
            "'mps'") in refused.output
    listed = runner.invoke(main, ["cases"]).output
    assert "numerics.mixed_divergence = 'ddaf' (-)" in listed


@pytest.mark.parametrize("name", NEW_SOURCES)
def test_each_source_holds_a_column_at_rest(name: str) -> None:
    # a few steps of the hydrostatic tank: pressure grows with depth toward rho g H
    sim = Simulation(case_config("hydrostatic", {"particles.spacing": 0.02,
                                                 "time.dt_fixed": 5e-4,
                                                 "numerics.source": name}))
    for _ in range(20):
        sim.step()
    state = sim.state
    fluid = state.kind == FLUID
    deep = fluid & (state.position[:, 1] < 0.1)
    assert np.all(np.isfinite(state.pressure))
    assert 0.6 * RHO0 * 9.81 * 0.38 < np.median(state.pressure[deep]) < 1.4 * RHO0 * 9.81 * 0.48
