"""Higher-order operators (issue 24, item 2; docs/operators.md): the CMPS gradient, the
corrective-matrix gradients and the higher-order Laplacian (HL) in the PPE.

Unless stated otherwise: l0 = 0.01 m, r_e = 2.1 l0 (the PND's), n0 of the ideal lattice,
and "disordered" means a lattice with every particle displaced by up to 0.3 l0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import L0, RHO0, disordered_points
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow import operators as op
from mpsflow.cases import case_config
from mpsflow.methods import GRADIENTS, LAPLACIANS, Lattice
from mpsflow.neighbors import find_pairs
from mpsflow.particles import DUMMY, FLUID, WALL
from mpsflow.pressure import assemble_ppe
from mpsflow.simulation import Simulation

RE = 2.1 * L0
N0 = op.lattice_constants(L0, RE, 2)[0]
THRESHOLD = 0.2  # numerics.correction_threshold's default
COMP = 0.45  # compressibility diagonal alpha_c rho0 / dt^2 at dt = 1e-3 s (1/m^2)


def gradient(pos, p, kind, form, corrected, re=RE, n0=N0, radius=2.2 * L0):
    indptr, indices = find_pairs(pos, radius)
    return op.mps_gradient(pos, np.ascontiguousarray(p, dtype=float), kind, indptr, indices, re,
                           n0, form, corrected, THRESHOLD)


def moment_quality(pos, kind, re=RE):
    """det M / (tr M / d)^d of every particle, M = sum_j w (r_ij x r_ij) / r^2 over its
    non-dummy neighbours within r_e, by numpy (the kernel's fallback test)."""
    d = pos.shape[1]
    quality = np.empty(pos.shape[0])
    for i in range(pos.shape[0]):
        r = pos - pos[i]
        r2 = (r * r).sum(axis=1)
        near = (r2 > 0.0) & (r2 < re * re) & (kind != DUMMY)
        w = re / np.sqrt(r2[near]) - 1.0
        m = np.einsum("k,ki,kj->ij", w / r2[near], r[near], r[near])
        with np.errstate(divide="ignore", invalid="ignore"):  # det of a singular M
            quality[i] = np.linalg.det(m) / (np.trace(m) / d) ** d if near.any() else 0.0
    return quality


def tank(seed, shape=(18, 16), jitter=0.3):
    """A disordered block: 2 dummy rows, 2 wall rows, fluid above with a free top (nothing
    above the last row) and free sides."""
    pos = disordered_points(np.random.default_rng(seed), shape, jitter)
    row = np.rint(pos[:, 1] / L0)
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    return pos, kind


# ------------------------------------------------------------ corrective-matrix gradient


def test_corrected_gradient_is_exact_for_linear_fields_at_surface_and_wall():
    # p = a.r + c on a disordered block with a free top and sides and a wall below: the
    # corrective matrix on p_j - p_i gives a to round-off on every fluid row whose moment
    # matrix passes the test (here all of them); the plain MPS gradient is off by O(1) at
    # the truncated supports and by O(jitter) inside.
    pos, kind = tank(seed=3)
    a, c = np.array([-2.0e3, 9.81e3]), 4.0e3
    p = pos @ a + c
    fluid = kind == FLUID
    corrected = fluid & (moment_quality(pos, kind) >= THRESHOLD)
    assert corrected.sum() == fluid.sum()
    exact = gradient(pos, p, kind, op.GRADIENT_DIFFERENCE, True)
    np.testing.assert_allclose(exact[corrected], np.broadcast_to(a, exact[corrected].shape),
                               rtol=0, atol=1e-9 * np.linalg.norm(a))
    plain = gradient(pos, p, kind, op.GRADIENT_MPS, False)
    error = np.linalg.norm(plain - a, axis=1) / np.linalg.norm(a)
    top = fluid & (np.rint(pos[:, 1] / L0) == pos[:, 1].max() // L0)
    assert error[top].min() > 0.1  # every surface particle is off by more than 10 %
    assert np.median(error[fluid]) > 1e-2
    # rows not fluid are 0
    assert np.all(exact[~fluid] == 0.0)


#: Field coefficients: no subnormal numbers (below 2.2e-308 a double keeps fewer than 53
#: bits, so the relative round-off bound below cannot hold; hypothesis found ay = 2.2e-313).
COEFFICIENT = st.floats(-1e4, 1e4, allow_subnormal=False)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), jitter=st.floats(0.0, 0.4),
       ax=COEFFICIENT, ay=COEFFICIENT, c=COEFFICIENT)
def test_corrected_gradient_of_a_random_linear_field_is_exact(seed, jitter, ax, ay, c):
    pos, kind = tank(seed, shape=(10, 10), jitter=jitter)
    a = np.array([ax, ay])
    p = pos @ a + c
    exact = gradient(pos, p, kind, op.GRADIENT_DIFFERENCE, True)
    corrected = (kind == FLUID) & (moment_quality(pos, kind) >= THRESHOLD)
    scale = np.linalg.norm(a) + abs(c) / L0  # round-off of p_j - p_i relative to |p|
    np.testing.assert_allclose(exact[corrected], np.broadcast_to(a, exact[corrected].shape),
                               rtol=0, atol=1e-10 * scale)


def test_corrected_gradient_is_exact_for_linear_fields_in_3d():
    # The 3 x 3 inverse (adjugate): a disordered 8 x 8 x 8 block, every face free.
    pos = disordered_points(np.random.default_rng(11), (8, 8, 8), 0.3)
    kind = np.full(len(pos), FLUID, dtype=np.int8)
    a = np.array([1.0e3, -2.0e3, 9.81e3])
    p = pos @ a - 3.0e3
    n0 = op.lattice_constants(L0, RE, 3)[0]
    exact = gradient(pos, p, kind, op.GRADIENT_DIFFERENCE, True, n0=n0)
    corrected = moment_quality(pos, kind) >= THRESHOLD
    assert corrected.mean() > 0.99
    np.testing.assert_allclose(exact[corrected], np.broadcast_to(a, exact[corrected].shape),
                               rtol=0, atol=1e-9 * np.linalg.norm(a))


@pytest.mark.parametrize("form", [op.GRADIENT_MPS, op.GRADIENT_CMPS, op.GRADIENT_DIFFERENCE])
def test_corrected_equals_uncorrected_on_the_full_lattice(make_lattice, form):
    # On the ideal lattice M = (n0/d) I, so C_i = d/n0: the correction changes nothing
    # inside (round-off), for every numerator; at the edges it does.
    lat = make_lattice((21, 21), radius_l0=2.2)
    p = np.random.default_rng(1).normal(1.0e3, 2.0e2, lat.n)
    args = (lat.position, p, lat.kind, lat.indptr, lat.indices, RE, N0, form)
    plain = op.mps_gradient(*args, False, THRESHOLD)
    corrected = op.mps_gradient(*args, True, THRESHOLD)
    inside = lat.interior(3)
    np.testing.assert_allclose(corrected[inside], plain[inside], rtol=0,
                               atol=1e-12 * np.abs(plain).max())
    corner = lat.index(0, 0)
    assert np.linalg.norm(corrected[corner] - plain[corner]) > 0.1 * np.linalg.norm(plain[corner])


def test_near_singular_moment_matrix_keeps_the_uncorrected_gradient():
    # A particle whose neighbours lie on one line (M of rank 1), one with two neighbours
    # on the same side (det M / (tr M / 2)^2 = 0.03) and one alone: each keeps d/n0.
    pos = np.array([[0.0, 0.0], [L0, 0.0], [-L0, 0.0], [2 * L0, 0.0],  # a line
                    [0.0, 10 * L0], [L0, 10 * L0], [1.5 * L0, 10.3 * L0],  # one-sided
                    [0.0, 20 * L0]])  # alone  # fmt: skip
    kind = np.full(len(pos), FLUID, dtype=np.int8)
    assert np.all(moment_quality(pos, kind)[[0, 4, 7]] < THRESHOLD)
    p = np.array([1.0, 5.0, -2.0, 3.0, 7.0, 2.0, 11.0, 4.0])
    for form in (op.GRADIENT_MPS, op.GRADIENT_DIFFERENCE):
        plain = gradient(pos, p, kind, form, False, radius=3 * L0)
        corrected = gradient(pos, p, kind, form, True, radius=3 * L0)
        np.testing.assert_array_equal(corrected[[0, 4, 7]], plain[[0, 4, 7]])
        assert np.all(np.isfinite(corrected))
    assert np.all(gradient(pos, p, kind, op.GRADIENT_MPS, True, radius=3 * L0)[7] == 0.0)


def test_p_hat_forms_are_exact_only_where_the_support_is_symmetric(make_lattice):
    # With p_hat the numerator carries (p_i - p_hat_i) sum_j r_ij w / r^2, a zeroth-order
    # term no matrix removes: mps-gc is exact inside the ideal lattice, not at its top
    # (6 % off for hydrostatic pressure there), where gc (p_j - p_i) is.
    lat = make_lattice((21, 21), radius_l0=2.2)
    a = np.array([3.0e2, -9.81e3])
    p = lat.position @ a + 5.0e3
    args = (lat.position, p, lat.kind, lat.indptr, lat.indices, RE, N0)
    g = op.mps_gradient(*args, op.GRADIENT_MPS, True, THRESHOLD)
    inside = lat.interior(3)
    np.testing.assert_allclose(g[inside], np.broadcast_to(a, g[inside].shape), rtol=0,
                               atol=1e-9 * np.linalg.norm(a))
    top = lat.index(10, -1)
    assert np.linalg.norm(g[top] - a) > 0.05 * np.linalg.norm(a)
    exact = op.mps_gradient(*args, op.GRADIENT_DIFFERENCE, True, THRESHOLD)
    np.testing.assert_allclose(exact[top], a, rtol=0, atol=1e-9 * np.linalg.norm(a))


# ------------------------------------------------------------ CMPS gradient


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cmps_pair_forces_sum_to_zero(seed):
    # Pair numerator symmetric in i and j, pair vector antisymmetric: over a fluid-only
    # set (every row computed) sum_i <grad p>_i = 0 to round-off (linear momentum), and
    # so is the angular momentum sum_i r_i x <grad p>_i. The MPS form (p_hat_i) is not.
    rng = np.random.default_rng(seed)
    pos = disordered_points(rng, (15, 12), 0.35)
    kind = np.full(len(pos), FLUID, dtype=np.int8)
    p = np.maximum(rng.normal(2.0e3, 1.0e3, len(pos)), 0.0)
    cmps = gradient(pos, p, kind, op.GRADIENT_CMPS, False)
    scale = np.abs(cmps).sum()
    assert np.abs(cmps.sum(axis=0)).max() <= 1e-13 * scale
    torque = pos[:, 0] * cmps[:, 1] - pos[:, 1] * cmps[:, 0]
    assert abs(torque.sum()) <= 1e-13 * scale * np.abs(pos).max()
    mps = gradient(pos, p, kind, op.GRADIENT_MPS, False)
    assert np.abs(mps.sum(axis=0)).max() > 1e-3 * np.abs(mps).sum()


def test_cmps_gradient_of_a_linear_field_vanishes_inside_the_lattice(make_lattice):
    # For p = a.r + c, p_hat_k = p_k - s with the same drop s for every interior particle,
    # so the CMPS numerator (p_j - p_hat_j) + (p_i - p_hat_i) = 2 s is constant and the
    # symmetric support sums it to 0: the literal CMPS form has no hydrostatic gradient
    # inside (docs/operators.md), where the MPS form gives a exactly. Measured: |g| below
    # 1e-10 of |a| (75 Pa/m, 0.8 %, three rows below the surface, where p_hat_j is cut).
    lat = make_lattice((21, 21), radius_l0=2.2)
    a = np.array([0.0, -9.81e3])
    p = lat.position @ a + 5.0e3
    args = (lat.position, p, lat.kind, lat.indptr, lat.indices, RE, N0)
    inside = lat.interior(5)  # p_hat_j of every neighbour j sees a full support too
    cmps = op.mps_gradient(*args, op.GRADIENT_CMPS, False, THRESHOLD)
    assert np.abs(cmps[inside]).max() <= 1e-10 * np.linalg.norm(a)
    mps = op.mps_gradient(*args, op.GRADIENT_MPS, False, THRESHOLD)
    np.testing.assert_allclose(mps[inside], np.broadcast_to(a, mps[inside].shape), rtol=0,
                               atol=1e-9 * np.linalg.norm(a))


def test_cmps_hand_example_and_constant_field():
    # Three particles, all within r_e: p_hat = min over each particle's neighbourhood.
    pos = np.array([[0.0, 0.0], [L0, 0.0], [0.0, 1.5 * L0], [L0, -0.5 * L0]])
    kind = np.array([FLUID, FLUID, FLUID, WALL], dtype=np.int8)
    p = np.array([3.0, 2.0, 6.0, 1.0])
    g = gradient(pos, p, kind, op.GRADIENT_CMPS, False, radius=3 * L0)
    w = lambda r: RE / r - 1.0 if r < RE else 0.0  # noqa: E731
    r = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    p_hat = np.array([min([p[i]] + [p[j] for j in range(4) if 0 < r[i, j] < RE])
                      for i in range(4)])
    q = p - p_hat
    expected = sum((q[j] + q[0]) * (pos[j] - pos[0]) * w(r[0, j]) / r[0, j] ** 2
                   for j in (1, 2, 3)) * 2.0 / N0
    np.testing.assert_allclose(g[0], expected, rtol=1e-13)
    assert np.all(g[3] == 0.0)  # wall rows are not computed
    const = gradient(pos, np.full(4, 987.0), kind, op.GRADIENT_CMPS, False, radius=3 * L0)
    assert np.all(const == 0.0)


def test_mps_form_is_the_default_and_unchanged():
    # The registered "mps" gradient calls the kernel with its defaults: the same bits.
    pos, kind = tank(seed=7)
    p = np.random.default_rng(7).normal(1.0e3, 3.0e2, len(pos))
    indptr, indices = find_pairs(pos, 2.2 * L0)
    default = op.mps_gradient(pos, p, kind, indptr, indices, RE, N0)
    explicit = op.mps_gradient(pos, p, kind, indptr, indices, RE, N0, op.GRADIENT_MPS, False,
                               0.5)
    np.testing.assert_array_equal(default, explicit)


# ------------------------------------------------------------ HL Laplacian


def hl_system(pos, kind, surface, constant=0.0, dim=2):
    lattice = Lattice(dim=dim, l0=L0, rho0=RHO0, h=1.3 * L0, re_pnd=RE, re_lap=4.0 * L0)
    component = LAPLACIANS["hl"].from_settings({"hl_constant": constant}, L0, lattice.h)
    return assemble_ppe(pos, np.asarray(kind, dtype=np.int8), np.asarray(surface, dtype=bool),
                        find_pairs(pos, 1.0001 * RE), component.coefficients(lattice),
                        diagonal=COMP), lattice


def hl_of_quadratic(lat, constant):
    """-(A p - c p) = <lap p>_HL on the unknowns, p = |r - centre|^2, top two rows Dirichlet
    (p extended by 0 there, as the matrix sees it)."""
    surface = lat.depth_from_top() < 2
    system, _ = hl_system(lat.position, lat.kind, surface, constant, lat.dim)
    centre = lat.position.mean(axis=0)
    p = ((lat.position - centre) ** 2).sum(axis=1)
    p[surface] = 0.0
    lap = -(system.matrix @ p[system.rows] - COMP * p[system.rows])
    full = np.zeros(lat.n)
    full[system.rows] = lap
    return full


@pytest.mark.parametrize("dim", [2, 3])
def test_hl_laplacian_of_a_quadratic_field_on_the_lattice(make_lattice, dim):
    # Normalised HL (hl_constant = 0): lap |r|^2 = 2d exactly inside the ideal lattice
    # (measured: |error| < 1e-11 relative). Khayyer & Gotoh's constant 5 - d instead
    # gives (5 - d) r_e sum_j (1/r_j) / n0 = 8.504 (2D, 2.13 x 4) and 6.439 (3D, 1.07 x 6)
    # at r_e = 2.1 l0: the paper's kernel is not normalised to the lattice at this radius
    # (docs/operators.md).
    lat = make_lattice((17, 17), radius_l0=2.2) if dim == 2 else \
        make_lattice((11, 11, 11), radius_l0=2.2)
    inside = lat.interior(4) & (lat.depth_from_top() >= 4)
    normalised = hl_of_quadratic(lat, 0.0)
    np.testing.assert_allclose(normalised[inside], 2.0 * dim, rtol=1e-11)
    n0 = op.lattice_constants(L0, RE, dim)[0]
    paper = hl_of_quadratic(lat, 5.0 - dim)
    expected = (5 - dim) * RE * op.lattice_inverse_distance(L0, RE, dim) / n0
    np.testing.assert_allclose(paper[inside], expected, rtol=1e-11)
    assert expected == pytest.approx({2: 8.504, 3: 6.439}[dim], abs=5e-3)


def test_hl_hand_coefficients():
    # a_ij = c r_e / (n0 r^3) inside r_e, 0 beyond (sqrt5 l0 > r_e) and for dummies.
    pos = np.array([[0, 0], [1, 0], [2, 0], [1, 1], [1, -1], [3, 1]], float) * L0
    kind = [FLUID, FLUID, FLUID, DUMMY, WALL, FLUID]
    surface = [True, False, False, False, False, True]
    system, lattice = hl_system(pos, kind, surface, constant=3.0)
    np.testing.assert_array_equal(system.rows, [1, 2, 4])
    a = lambda r: 3.0 * RE / (lattice.n0 * (r * L0) ** 3)  # noqa: E731
    s2 = math.sqrt(2.0)
    expected = np.array([
        [2 * a(1) + a(1) + COMP, -a(1), -a(1)],  # 1: 0 (surface), 2, 4; dummy 3 skipped
        [-a(1), a(1) + a(2) + a(s2) + a(s2) + COMP, -a(s2)],  # 2: 1, 0, 4, 5 (surface)
        [-a(1), -a(s2), a(1) + a(s2) + a(s2) + COMP],  # 4: 1, 0, 2
    ])  # fmt: skip
    got = system.matrix.toarray()
    np.testing.assert_allclose(got, expected, rtol=1e-12)


@pytest.mark.parametrize("constant", [0.0, 3.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_hl_ppe_matrix_is_a_symmetric_m_matrix(seed, constant):
    # Disordered tank with walls, dummies and PND surface flags: symmetric, off-diagonals
    # -a_ij <= 0, positive diagonal, diagonally dominant by the compressibility term and
    # positive definite.
    pos, kind = tank(seed, shape=(16, 20))
    indptr, indices = find_pairs(pos, RE)
    n = op.pnd(pos, kind, indptr, indices, RE)
    surface = (kind != DUMMY) & (n < 0.97 * N0)
    system, _ = hl_system(pos, kind, surface, constant)
    dense = system.matrix.toarray()
    scale = np.abs(dense).max()
    assert np.abs(dense - dense.T).max() <= 1e-12 * scale
    off = dense - np.diag(np.diag(dense))
    assert off.max() <= 0.0 and np.count_nonzero(off) > 4 * dense.shape[0]
    assert np.all(np.diag(dense) > 0.0)
    margin = np.diag(dense) - np.abs(off).sum(axis=1)
    assert np.all(margin >= COMP - 1e-10 * scale)
    assert np.linalg.eigvalsh(dense).min() > 0.0


# ------------------------------------------------------------ registered components


def test_the_new_operators_are_registered_with_their_options():
    assert {"cmps", "mps-gc", "cmps-gc", "gc"} <= set(GRADIENTS.names())
    assert "hl" in LAPLACIANS
    config = case_config("hydrostatic", {"numerics.gradient": "cmps-gc",
                                         "numerics.correction_threshold": 0.5,
                                         "numerics.laplacian": "hl",
                                         "numerics.hl_constant": 3.0})
    sim = Simulation(config)
    assert sim.scheme.gradient.name == "cmps-gc" and sim.scheme.gradient.min_quality == 0.5
    assert sim.scheme.laplacian.constant == 3.0
    assert sim.scheme.laplacian.radius(sim.scheme.lattice) == sim.scheme.lattice.re_pnd


@pytest.mark.parametrize("gradient, laplacian", [("cmps", "sph"), ("mps-gc", "hl"),
                                                 ("cmps-gc", "sph"), ("gc", "hl")])
def test_a_few_steps_with_each_new_operator(gradient, laplacian):
    sim = Simulation(case_config("hydrostatic", {
        "particles.spacing": 0.02, "time.dt_fixed": 5e-4, "numerics.gradient": gradient,
        "numerics.laplacian": laplacian}))
    for _ in range(5):
        sim.step()
    fluid = sim.state.kind == FLUID
    assert np.all(np.isfinite(sim.state.pressure)) and sim.state.pressure[fluid].max() > 0.0
