"""MPS and SPH operators on regular and disordered particle sets (equations.md sections 3-6).

Unless stated otherwise: l0 = 0.01 m, rho0 = 1000 kg/m^3, m = rho0 l0^d,
quadratic kernel with h = 1.3 l0 and eta = 0.1 h (section 15 defaults), and
"interior" means at least 5 l0 from every edge of the 41 x 41 lattice, which
puts the whole support of the particle *and of its neighbours* (for the
summation density) inside the lattice.

The spec's section 6 numbers are dimensionless: for u = (0, U) the table
gives D l0 / U, for u = (0, y) it gives D with y measured from the surface row
(BDAF and SDAF depend on the origin of y through S_i = sum_j grad_i W_ij;
DDAF does not).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import L0, RHO0, disordered_points
from helpers import sph_laplacian
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow import operators as op
from mpsflow.kernels import quadratic_alpha
from mpsflow.neighbors import find_pairs
from mpsflow.particles import DUMMY, FLUID, WALL

FORMULAS = {"bdaf": op.BDAF, "ddaf": op.DDAF, "sdaf": op.SDAF}


def sph_setup(h_l0=1.3, dim=2):
    h = h_l0 * L0
    return h, quadratic_alpha(h, dim), 0.1 * h, RHO0 * L0**dim


def summation_density(lat, h_l0=1.3, kind=None):
    h, alpha, _, mass = sph_setup(h_l0, lat.dim)
    kind = lat.kind if kind is None else kind
    return op.sph_density(lat.position, kind, lat.indptr, lat.indices, h, alpha, mass, False)


def divergence(lat, u, rho, name, h_l0=1.3, kind=None):
    h, alpha, _, mass = sph_setup(h_l0, lat.dim)
    kind = lat.kind if kind is None else kind
    return op.divergence(
        lat.position, np.ascontiguousarray(u, dtype=float), kind, rho, lat.indptr, lat.indices,
        h, alpha, mass, FORMULAS[name],
    )


def sph_grad(lat, field, rho, h_l0=1.3, form=op.GRADIENT_DIFFERENCE, kind=None):
    h, alpha, _, mass = sph_setup(h_l0, lat.dim)
    kind = lat.kind if kind is None else kind
    return op.sph_gradient(
        lat.position, np.ascontiguousarray(field, dtype=float), kind, rho, lat.indptr,
        lat.indices, h, alpha, mass, form,
    )


def sph_lap(lat, field, h_l0=1.3, kind=None):
    h, alpha, eta, _ = sph_setup(h_l0, lat.dim)
    kind = lat.kind if kind is None else kind
    return sph_laplacian(
        lat.position, np.ascontiguousarray(field, dtype=float), kind, lat.indptr, lat.indices,
        h, alpha, eta, L0**lat.dim,
    )


def brute_lattice_sums(re_l0, dim):
    """n0 = sum w, lambda = sum r^2 w / sum w over integer offsets (in units of l0)."""
    m = 6
    offs = np.array(list(itertools.product(range(-m, m + 1), repeat=dim)), dtype=float)
    r = np.sqrt((offs**2).sum(axis=1))
    r = r[(r > 0) & (r < re_l0)]
    w = re_l0 / r - 1.0
    return w.sum(), (r * r * w).sum() / w.sum()


# ------------------------------------------------------------------ PND, n0, lambda


def test_lattice_constants_2d_re21_by_hand():
    # Section 3 on the square lattice, r_e = 2.1 l0: neighbours at l0 (4), sqrt2 l0 (4)
    # and 2 l0 (4): n0 = 4 (2.1 - 1) + 4 (2.1/sqrt2 - 1) + 4 (2.1/2 - 1) = 6.5397...
    ws = 2.1 / math.sqrt(2.0) - 1.0
    n0 = 4 * 1.1 + 4 * ws + 4 * 0.05
    lam = (4 * 1.0 * 1.1 + 4 * 2.0 * ws + 4 * 4.0 * 0.05) / n0 * L0**2
    got_n0, got_lam = op.lattice_constants(L0, 2.1 * L0, 2)
    assert got_n0 == pytest.approx(n0, rel=1e-12)
    assert got_n0 == pytest.approx(6.539697, abs=1e-6)
    assert got_lam == pytest.approx(lam, rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("re_l0", [2.1, 3.1, 4.0])
def test_lattice_constants_brute_force(dim, re_l0):
    # Brute-force sums over all integer offsets within r_e; n0 is scale-free and
    # lambda scales as l0^2.
    n0, lam = brute_lattice_sums(re_l0, dim)
    for l0 in (1.0, L0, 0.004):
        got_n0, got_lam = op.lattice_constants(l0, re_l0 * l0, dim)
        assert got_n0 == pytest.approx(n0, rel=1e-12)
        assert got_lam == pytest.approx(lam * l0 * l0, rel=1e-12)
    with pytest.raises(ValueError):
        op.lattice_constants(0.0, 1.0, dim)
    with pytest.raises(ValueError):
        op.lattice_constants(1.0, -1.0, dim)


def test_lattice_constants_3d_re21_by_hand():
    # Cubic lattice, r_e = 2.1 l0: 6 at l0, 12 at sqrt2, 8 at sqrt3, 6 at 2 l0.
    w1, w2, w3, w4 = 1.1, 2.1 / math.sqrt(2) - 1, 2.1 / math.sqrt(3) - 1, 0.05
    n0 = 6 * w1 + 12 * w2 + 8 * w3 + 6 * w4
    lam = (6 * w1 + 12 * 2 * w2 + 8 * 3 * w3 + 6 * 4 * w4) / n0
    got_n0, got_lam = op.lattice_constants(1.0, 2.1, 3)
    assert got_n0 == pytest.approx(n0, rel=1e-12)
    assert got_lam == pytest.approx(lam, rel=1e-12)


@pytest.mark.parametrize("re_l0", [2.1, 3.1, 4.0])
def test_pnd_interior_equals_n0_2d(lattice2d, re_l0):
    # Section 3: n0 is the PND of an interior particle of the initial lattice.
    lat = lattice2d
    n = op.pnd(lat.position, lat.kind, lat.indptr, lat.indices, re_l0 * L0)
    n0, _ = op.lattice_constants(L0, re_l0 * L0, 2)
    interior = lat.interior(5)
    assert interior.sum() == 31 * 31
    np.testing.assert_allclose(n[interior], n0, rtol=1e-12)
    # truncated supports at the edge: corner < edge < interior
    corner, edge = lat.index(0, 0), lat.index(0, 20)
    assert n[corner] < n[edge] < 0.97 * n0


@pytest.mark.parametrize("re_l0, margin", [(2.1, 3), (3.1, 4)])
def test_pnd_interior_equals_n0_3d(lattice3d, re_l0, margin):
    lat = lattice3d
    n = op.pnd(lat.position, lat.kind, lat.indptr, lat.indices, re_l0 * L0)
    n0, _ = op.lattice_constants(L0, re_l0 * L0, 3)
    interior = lat.interior(margin)
    assert interior.sum() == (13 - 2 * margin) ** 3
    np.testing.assert_allclose(n[interior], n0, rtol=1e-12)


def test_pnd_counts_dummies_but_skips_dummy_rows(lattice2d):
    # Section 7: dummies count in the PND of other particles; their own row is 0.
    lat = lattice2d
    kind = lat.kind
    kind[lat.coords[:, 1] < 3] = DUMMY  # bottom three rows become dummies
    re = 2.1 * L0
    n_all = op.pnd(lat.position, lat.kind, lat.indptr, lat.indices, re)
    n = op.pnd(lat.position, kind, lat.indptr, lat.indices, re)
    assert np.all(n[kind == DUMMY] == 0.0)
    np.testing.assert_array_equal(n[kind != DUMMY], n_all[kind != DUMMY])


# ------------------------------------------------------------------ MPS gradient


@pytest.mark.parametrize("re_l0", [2.1, 4.0])
def test_mps_gradient_linear_field_exact_interior_2d(lattice2d, re_l0):
    # p = a.x + c. On a full lattice sum_j (r_j - r_i) w / r^2 = 0 and
    # sum_j (r_j - r_i)(r_j - r_i)^T w / r^2 = (n0/d) I by symmetry, so the p_hat
    # term drops out and <grad p> = a exactly (round-off, 1e-10 relative).
    lat = lattice2d
    a = np.array([123.4, -56.7])
    p = lat.position @ a + 4321.0
    n0, _ = op.lattice_constants(L0, re_l0 * L0, 2)
    g = op.mps_gradient(lat.position, p, lat.kind, lat.indptr, lat.indices, re_l0 * L0, n0)
    interior = lat.interior(5)
    np.testing.assert_allclose(g[interior], np.broadcast_to(a, g[interior].shape),
                               rtol=0, atol=1e-10 * np.linalg.norm(a))
    # p_hat = min makes the edge rows inexact (the one-sided support no longer
    # cancels the p_hat term): the spec's interior-only claim is real.
    corner = lat.index(0, 0)
    assert np.linalg.norm(g[corner] - a) > 1e-2 * np.linalg.norm(a)


def test_mps_gradient_linear_field_exact_interior_3d(lattice3d):
    lat = lattice3d
    a = np.array([10.0, -20.0, 30.0])
    p = lat.position @ a + 7.0
    re = 2.1 * L0
    n0, _ = op.lattice_constants(L0, re, 3)
    g = op.mps_gradient(lat.position, p, lat.kind, lat.indptr, lat.indices, re, n0)
    interior = lat.interior(3)
    np.testing.assert_allclose(g[interior], np.broadcast_to(a, g[interior].shape),
                               rtol=0, atol=1e-10 * np.linalg.norm(a))


def test_mps_gradient_constant_field_zero_everywhere(lattice2d):
    # p_j - p_hat = 0 for every pair when p is constant, edges included (exact).
    lat = lattice2d
    re = 2.1 * L0
    n0, _ = op.lattice_constants(L0, re, 2)
    g = op.mps_gradient(lat.position, np.full(lat.n, 987.0), lat.kind, lat.indptr,
                        lat.indices, re, n0)
    assert np.all(g == 0.0)


def test_mps_gradient_hand_example():
    # Section 3 gradient with p_hat = min(p_i, p_j) over neighbours within r_e,
    # dummies excluded from the min and the sum, walls included, computed by hand.
    re = 2.1 * L0
    n0 = 6.0  # any positive value; the formula is linear in 1/n0
    pos = np.array([
        [0.0, 0.0],    # 0 fluid, p = 3 (the particle evaluated)
        [L0, 0.0],     # 1 fluid, p = 2
        [0.0, 1.5 * L0],  # 2 fluid, p = 1 -> p_hat
        [-L0, 0.0],    # 3 dummy, p = -5: excluded
        [0.0, -L0],    # 4 wall,  p = 4: included
        [3 * L0, 0.0],  # 5 fluid, p = -100, outside r_e: excluded from the min
    ])  # fmt: skip
    kind = np.array([FLUID, FLUID, FLUID, DUMMY, WALL, FLUID], dtype=np.int8)
    p = np.array([3.0, 2.0, 1.0, -5.0, 4.0, -100.0])
    indptr, indices = find_pairs(pos, 4 * L0)
    g = op.mps_gradient(pos, p, kind, indptr, indices, re, n0)
    w = lambda r: re / r - 1.0  # noqa: E731
    p_hat = 1.0
    expected = (2.0 / n0) * (
        (2.0 - p_hat) * np.array([L0, 0.0]) * w(L0) / L0**2
        + (1.0 - p_hat) * np.array([0.0, 1.5 * L0]) * w(1.5 * L0) / (1.5 * L0) ** 2
        + (4.0 - p_hat) * np.array([0.0, -L0]) * w(L0) / L0**2
    )
    np.testing.assert_allclose(g[0], expected, rtol=1e-13)
    # only fluid rows are computed
    assert np.all(g[[3, 4]] == 0.0)


# ------------------------------------------------------------------ MPS Laplacian


@pytest.mark.parametrize("re_l0", [2.1, 3.1, 4.0])
def test_mps_laplacian_of_r2_is_2d_interior_2d(lattice2d, re_l0):
    # phi = |r - c|^2: phi_j - phi_i = 2 (r_i - c).dr + |dr|^2; sum w dr = 0 on the
    # full lattice and sum |dr|^2 w = lambda n0, so <lap phi> = 2d exactly.
    # A second column (linear field) must give 0 in the interior.
    lat = lattice2d
    re = re_l0 * L0
    n0, lam = op.lattice_constants(L0, re, 2)
    c = np.array([0.123, 0.345])
    field = np.stack([((lat.position - c) ** 2).sum(axis=1), lat.position @ [3.0, -2.0]], 1)
    lap = op.mps_laplacian(lat.position, field, lat.kind, lat.indptr, lat.indices, re, n0, lam)
    interior = lat.interior(5)
    np.testing.assert_allclose(lap[interior, 0], 4.0, rtol=1e-10)
    np.testing.assert_allclose(lap[interior, 1], 0.0, atol=1e-10 * 5.0 / L0)


@pytest.mark.parametrize("re_l0, margin", [(2.1, 3), (3.1, 4)])
def test_mps_laplacian_of_r2_is_2d_interior_3d(lattice3d, re_l0, margin):
    lat = lattice3d
    re = re_l0 * L0
    n0, lam = op.lattice_constants(L0, re, 3)
    field = ((lat.position - 0.06) ** 2).sum(axis=1)[:, None]
    lap = op.mps_laplacian(lat.position, field, lat.kind, lat.indptr, lat.indices, re, n0, lam)
    np.testing.assert_allclose(lap[lat.interior(margin), 0], 6.0, rtol=1e-10)


def test_mps_laplacian_fluid_rows_only(lattice2d):
    lat = lattice2d
    kind = lat.kind
    kind[::7] = WALL
    kind[::11] = DUMMY
    re = 4.0 * L0
    n0, lam = op.lattice_constants(L0, re, 2)
    field = (lat.position**2).sum(axis=1)[:, None]
    lap = op.mps_laplacian(lat.position, field, kind, lat.indptr, lat.indices, re, n0, lam)
    assert np.all(lap[kind != FLUID] == 0.0)
    # all kinds are neighbours: interior fluid rows are unchanged
    ref = op.mps_laplacian(lat.position, field, lat.kind, lat.indptr, lat.indices, re, n0, lam)
    fl = kind == FLUID
    np.testing.assert_array_equal(lap[fl], ref[fl])


# ------------------------------------------------------------------ SPH Laplacian


@pytest.mark.parametrize("h_l0, spec_value", [(1.2, 3.95), (1.3, 4.05)])
def test_sph_laplacian_of_r2_matches_spec_table(lattice2d, h_l0, spec_value):
    # Section 5 table ("lattice check", exact answer 4): interior 3.95 at h = 1.2 l0
    # and 4.05 at h = 1.3 l0. The spec rounds to 2 decimals -> tolerance 0.01
    # (the code gives 3.9535 and 4.0478).
    lat = lattice2d
    phi = ((lat.position - 0.2) ** 2).sum(axis=1)
    lap = sph_lap(lat, phi, h_l0)
    interior = lat.interior(5)
    values = lap[interior]
    assert np.ptp(values) < 1e-9 * 4.0  # uniform in the interior
    assert values.mean() == pytest.approx(spec_value, abs=0.01)
    assert values.mean() == pytest.approx(4.0, rel=0.02)  # within 2 % of the exact 2d


@pytest.mark.parametrize("h_l0", [1.2, 1.3])
@pytest.mark.parametrize("dim", [2, 3])
def test_sph_laplacian_bracketed_by_correction_tensor(lattice2d, lattice3d, h_l0, dim):
    # Derived bound [D]: with phi = |r - r_i|^2,
    #   <lap phi>_i = 2 sum_j V (-r W') r^2/(r^2+eta^2) and tr C_i = sum_j V (-r W'),
    # with -r W' >= 0, so 2 tr(C) g(r_min) <= <lap phi>_i <= 2 tr(C) g(r_max),
    # g(r) = r^2/(r^2+eta^2), r_min = l0, r_max < 2h. tr C comes from the SPH
    # difference gradient of phi = x_k with rho = rho0 (V = l0^d).
    lat = lattice2d if dim == 2 else lattice3d
    margin = 5 if dim == 2 else 3
    h, _, eta, _ = sph_setup(h_l0, dim)
    rho = np.full(lat.n, RHO0)
    trace = sum(sph_grad(lat, lat.position[:, k], rho, h_l0)[:, k] for k in range(dim))
    probe = np.flatnonzero(lat.interior(margin))[0]
    phi = ((lat.position - lat.position[probe]) ** 2).sum(axis=1)
    lap = sph_lap(lat, phi, h_l0)[probe]
    g = lambda r: r * r / (r * r + eta * eta)  # noqa: E731
    assert 2 * trace[probe] * g(L0) <= lap <= 2 * trace[probe] * g(2 * h)
    assert lap == pytest.approx(2 * dim, rel=0.05)  # 3D: 5.72 (h=1.2), 6.17 (h=1.3)


@pytest.mark.parametrize("h_l0", [1.2, 1.3])
def test_sph_laplacian_surface_particle(half_plane, h_l0):
    # Section 5 table: "free-surface particle ~ 2.5" (kernel truncation). With the
    # origin at the surface particle (|r - r_s|^2) the code gives 2.478 / 2.487.
    lat = half_plane
    s = lat.index(20, -1)
    phi = ((lat.position - lat.position[s]) ** 2).sum(axis=1)
    assert sph_lap(lat, phi, h_l0)[s] == pytest.approx(2.5, abs=0.05)


def test_sph_laplacian_constant_and_linear(lattice2d):
    # Constant -> exactly 0 everywhere; linear -> 0 in the interior (round-off
    # relative to |a| / l0); dummy rows 0, dummies not neighbours.
    lat = lattice2d
    assert np.all(sph_lap(lat, np.full(lat.n, 3.3)) == 0.0)
    a = np.array([5.0, -7.0])
    lap = sph_lap(lat, lat.position @ a)
    np.testing.assert_allclose(lap[lat.interior(5)], 0.0, atol=1e-10 * np.linalg.norm(a) / L0)
    kind = lat.kind
    kind[lat.coords[:, 0] < 2] = DUMMY
    # a particle 2 columns from the dummies: its left neighbours are gone, so the
    # Laplacian of |r - r_probe|^2 drops well below the full-support 4.05
    probe = lat.index(2, 20)
    phi = ((lat.position - lat.position[probe]) ** 2).sum(axis=1)
    lap_d = sph_lap(lat, phi, kind=kind)
    assert np.all(lap_d[kind == DUMMY] == 0.0)
    assert lap_d[probe] < 0.9 * sph_lap(lat, phi)[probe]


# ------------------------------------------------------------------ SPH gradient


def test_sph_gradient_linear_field_correction_tensor(lattice2d):
    # Section 6: every form returns a . C with C = sum_j V (r_j - r_i) (x) grad_i W_ij
    # = 1.021 I at h = 1.3 l0 and V = l0^2 (rho = rho0). Spec gives 4 significant
    # digits -> |C - 1.021| < 5e-4 (code: 1.020513). Within 2.5 % of the exact a.
    lat = lattice2d
    rho = np.full(lat.n, RHO0)
    interior = lat.interior(5)
    a = np.array([3.0, -4.0])
    g = sph_grad(lat, lat.position @ a + 11.0, rho)[interior]
    ratio = g / a
    assert np.ptp(ratio) < 1e-9
    assert ratio.mean() == pytest.approx(1.021, abs=5e-4)
    np.testing.assert_allclose(g, np.broadcast_to(a, g.shape), rtol=0.025)
    # exact linearity in the field (round-off)
    b = np.array([-1.5, 0.25])
    g_b = sph_grad(lat, lat.position @ b, rho)[interior]
    g_ab = sph_grad(lat, lat.position @ (a + 2 * b) + 11.0, rho)[interior]
    np.testing.assert_allclose(g_ab, g + 2 * g_b, rtol=0, atol=1e-12 * 10 / L0)


def test_sph_gradient_with_summation_density(lattice2d):
    # With summation density V_i = m/rho_i: rho_i/rho0 = 1.0500 in the interior at
    # h = 1.3 l0, so grad = a 1.0205/1.0500 = 0.972 a (the spec's 0.972 of section 6).
    lat = lattice2d
    rho = summation_density(lat)
    interior = lat.interior(5)
    assert rho[interior].mean() / RHO0 == pytest.approx(1.0500, abs=1e-4)
    g = sph_grad(lat, lat.position[:, 1], rho)[interior, 1]
    assert g.mean() == pytest.approx(0.972, abs=5e-4)


def test_sph_gradient_constant_field(lattice2d, half_plane):
    # Difference form: exactly 0 for a constant field everywhere. The symmetric
    # form gives 2 c rho_i sum m/rho_j^2 grad W: 0 in the interior, not at the surface.
    for lat in (lattice2d, half_plane):
        rho = summation_density(lat)
        g = sph_grad(lat, np.full(lat.n, 5.0), rho)
        assert np.all(g == 0.0)
    lat = half_plane
    rho = summation_density(lat)
    gs = sph_grad(lat, np.full(lat.n, 5.0), rho, form=op.GRADIENT_SYMMETRIC)
    deep = lat.interior(6)
    np.testing.assert_allclose(gs[deep], 0.0, atol=1e-10 * 5.0 / L0)
    assert abs(gs[lat.index(20, -1), 1]) > 100.0  # code: -408 1/m (c = 5): clearly nonzero


def test_surface_correction_tensor(half_plane):
    # Section 6: C ~ diag(0.74, 0.51) at a surface particle (h = 1.3 l0, V = l0^2).
    # G^D(phi = x_k) = C^T e_k. Code: diag(0.7443, 0.5103), off-diagonal 0.
    lat = half_plane
    rho = np.full(lat.n, RHO0)
    s = lat.index(20, -1)
    gx = sph_grad(lat, lat.position[:, 0], rho)[s]
    gy = sph_grad(lat, lat.position[:, 1], rho)[s]
    assert gx[0] == pytest.approx(0.74, abs=0.005)
    assert gy[1] == pytest.approx(0.51, abs=0.005)
    assert abs(gx[1]) < 1e-12 and abs(gy[0]) < 1e-12


# ------------------------------------------------------------------ divergence


def test_divergence_constant_field(lattice2d):
    # Section 6 consistency: constant u -> 0 in the interior for all three (round-off,
    # 1e-10 |u|/l0); DDAF gives 0 everywhere including edges and corners. BDAF and
    # SDAF are not 0 at the corner (S_i != 0 there).
    lat = lattice2d
    rho = summation_density(lat)
    u = np.tile([0.37, -1.21], (lat.n, 1))
    scale = np.linalg.norm(u[0]) / L0
    interior = lat.interior(5)
    corner = lat.index(0, 0)
    for name in FORMULAS:
        d = divergence(lat, u, rho, name)
        np.testing.assert_allclose(d[interior], 0.0, atol=1e-10 * scale)
        if name == "ddaf":
            np.testing.assert_allclose(d, 0.0, atol=1e-10 * scale)
        else:
            assert abs(d[corner]) > 0.1 * scale


def test_divergence_linear_field_interior(lattice2d):
    # Section 6 table, interior of u = (0, y): 0.972 for all three (h = 1.3 l0,
    # summation density). The brief asks for 0.005; the code gives 0.97190.
    # More precisely D = tr(A) C rho0/rho_i for u = A r + c (C isotropic here).
    lat = lattice2d
    rho = summation_density(lat)
    interior = lat.interior(5)
    u = np.zeros((lat.n, 2))
    u[:, 1] = lat.position[:, 1]
    values = {name: divergence(lat, u, rho, name)[interior] for name in FORMULAS}
    for name, v in values.items():
        assert v.mean() == pytest.approx(0.972, abs=0.005), name
        np.testing.assert_allclose(v, values["ddaf"], rtol=1e-10)
    c = sph_grad(lat, lat.position[:, 0], np.full(lat.n, RHO0))[interior, 0]
    rng = np.random.default_rng(7)
    A = rng.normal(size=(2, 2))
    u = lat.position @ A.T + [0.3, -0.2]
    expected = np.trace(A) * c * RHO0 / rho[interior]
    scale = np.abs(u).max() / L0  # size of the individual pair terms
    for name in FORMULAS:
        np.testing.assert_allclose(divergence(lat, u, rho, name)[interior], expected,
                                   rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("field, depth, spec", [
    ("one", 0, (-0.39, 0.0, -0.82)),
    ("one", 1, (-0.004, 0.0, 0.017)),
    ("one", 2, (0.040, 0.0, 0.092)),
    ("one", 10, (0.0, 0.0, 0.0)),
    ("y", 0, (0.49, 0.65, 0.38)),
    ("y", 10, (0.972, 0.972, 0.972)),
])  # fmt: skip
def test_divergence_half_plane_table(half_plane, field, depth, spec):
    # Section 6 table (half-plane lattice, h = 1.3 l0, summation density), values
    # (BDAF, DDAF, SDAF). Tolerance: half a unit of the spec's last printed digit.
    # u = (0, 1): reported as D l0 (spec lengths in units of l0). Code:
    #   surface (-0.3937, 0, -0.8158); depth 1 (-0.0044, 0, 0.0173);
    #   depth 2 (0.0404, 0, 0.0919).
    # u = (0, y - y_surface): surface (0.4933, 0.6473, 0.3760); interior 0.9719.
    lat = half_plane
    rho = summation_density(lat)
    i = lat.index(20, -1 - depth)
    assert lat.depth_from_top()[i] == depth
    u = np.zeros((lat.n, 2))
    if field == "one":
        u[:, 1] = 1.0
        scale = L0
    else:
        u[:, 1] = lat.position[:, 1] - lat.position[lat.index(20, -1), 1]
        scale = 1.0
    decimals = {0: 2, 1: 3, 2: 3, 10: 3}[depth]
    tol = 0.5 * 10.0**-decimals + 1e-9
    got = tuple(divergence(lat, u, rho, name)[i] * scale for name in ("bdaf", "ddaf", "sdaf"))
    for name, g, s in zip(("bdaf", "ddaf", "sdaf"), got, spec, strict=True):
        assert g == pytest.approx(s, abs=tol), f"{name}: code {g:.4f}, spec {s}"


def test_divergence_dummies_ignored(lattice2d):
    # Dummies neither have a row nor act as neighbours (section 7): giving them an
    # absurd velocity or density changes nothing.
    lat = lattice2d
    kind = lat.kind
    kind[lat.coords[:, 1] < 3] = DUMMY
    rho = summation_density(lat, kind=kind)
    rng = np.random.default_rng(8)
    u = rng.normal(size=(lat.n, 2))
    u2 = u.copy()
    u2[kind == DUMMY] = 1e6
    rho2 = rho.copy()
    rho2[kind == DUMMY] = 1e-3
    for name in FORMULAS:
        d1 = divergence(lat, u, rho, name, kind=kind)
        d2 = divergence(lat, u2, rho2, name, kind=kind)
        assert np.all(d1[kind == DUMMY] == 0.0)
        np.testing.assert_array_equal(d1, d2)


def _disordered(seed, shape=(14, 14), jitter=0.35, h_l0=1.3):
    pos = disordered_points(np.random.default_rng(seed), shape, jitter)
    indptr, indices = find_pairs(pos, 2 * h_l0 * L0)
    return pos, indptr, indices


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), jitter=st.floats(0.0, 0.45),
       wall_fraction=st.floats(0.0, 0.3), dummy_fraction=st.floats(0.0, 0.3))
def test_bdaf_is_mean_of_ddaf_sdaf_at_constant_density(seed, jitter, wall_fraction,
                                                       dummy_fraction):
    # Section 6 relation [D]: with uniform density (m_j/rho_j = V0),
    # D^B = (D^D + D^S)/2 exactly, for any particle set and any velocities.
    rng = np.random.default_rng(seed)
    pos = disordered_points(rng, (12, 12), jitter)
    kind = np.full(pos.shape[0], FLUID, dtype=np.int8)
    roll = rng.uniform(size=pos.shape[0])
    kind[roll < wall_fraction] = WALL
    kind[roll > 1.0 - dummy_fraction] = DUMMY
    u = rng.normal(size=pos.shape)
    indptr, indices = find_pairs(pos, 2.6 * L0)
    h, alpha, _, mass = sph_setup()
    rho = np.full(pos.shape[0], RHO0)
    d = {name: op.divergence(pos, u, kind, rho, indptr, indices, h, alpha, mass, f)
         for name, f in FORMULAS.items()}
    scale = np.abs(u).max() / L0
    np.testing.assert_allclose(d["bdaf"], 0.5 * (d["ddaf"] + d["sdaf"]), rtol=0,
                               atol=1e-10 * scale)
    assert np.all(d["bdaf"][kind == DUMMY] == 0.0)


def test_discrete_adjoint_identities():
    # Section 6 "discrete adjoints" with V_i = m/rho_i (summation density), all fluid:
    #   sum_i V_i p_i D^D_i(u) = - sum_i V_i u_i . G^S_i(p)
    #   sum_i V_i p_i D^S_i(u) = - sum_i V_i u_i . G^D_i(p)
    # These fail if any operator uses the wrong sign or density weighting.
    h, alpha, _, mass = sph_setup()
    for seed in (1, 2, 3):
        pos, indptr, indices = _disordered(seed)
        n = pos.shape[0]
        kind = np.full(n, FLUID, dtype=np.int8)
        rng = np.random.default_rng(seed + 100)
        u = rng.normal(size=(n, 2))
        p = rng.normal(size=n)
        rho = op.sph_density(pos, kind, indptr, indices, h, alpha, mass, False)
        vol = mass / rho
        dd = op.divergence(pos, u, kind, rho, indptr, indices, h, alpha, mass, op.DDAF)
        ds = op.divergence(pos, u, kind, rho, indptr, indices, h, alpha, mass, op.SDAF)
        gs = op.sph_gradient(pos, p, kind, rho, indptr, indices, h, alpha, mass,
                             op.GRADIENT_SYMMETRIC)
        gd = op.sph_gradient(pos, p, kind, rho, indptr, indices, h, alpha, mass,
                             op.GRADIENT_DIFFERENCE)
        lhs1, rhs1 = (vol * p * dd).sum(), -(vol[:, None] * u * gs).sum()
        lhs2, rhs2 = (vol * p * ds).sum(), -(vol[:, None] * u * gd).sum()
        scale = (vol * np.abs(p) * (np.abs(dd) + np.abs(ds))).sum()
        assert lhs1 == pytest.approx(rhs1, abs=1e-10 * scale)
        assert lhs2 == pytest.approx(rhs2, abs=1e-10 * scale)
        assert abs(lhs1) > 1e-6 * scale  # not trivially zero


def test_ddaf_equals_difference_gradient_componentwise():
    # D^D_i(u) = (1/rho_i) sum_j m (u_j - u_i) . grad_i W_ij = sum_k G^D_k(u_k)_i
    # on a disordered set (identity of the two formulas in section 6).
    h, alpha, _, mass = sph_setup()
    pos, indptr, indices = _disordered(9)
    n = pos.shape[0]
    kind = np.full(n, FLUID, dtype=np.int8)
    rho = op.sph_density(pos, kind, indptr, indices, h, alpha, mass, False)
    u = np.random.default_rng(10).normal(size=(n, 2))
    dd = op.divergence(pos, u, kind, rho, indptr, indices, h, alpha, mass, op.DDAF)
    gsum = sum(
        op.sph_gradient(pos, np.ascontiguousarray(u[:, k]), kind, rho, indptr, indices, h,
                        alpha, mass, op.GRADIENT_DIFFERENCE)[:, k]
        for k in range(2)
    )
    np.testing.assert_allclose(dd, gsum, rtol=1e-12, atol=1e-12 * np.abs(dd).max())


def test_sph_density_interior_and_self_term(lattice2d):
    # Section 4 summation density incl. self term W(0) = 3/4 alpha: interior value
    # from a hand sum over lattice offsets with r < 2.6 l0 (0, 1, sqrt2, 2, sqrt5).
    lat = lattice2d
    h, alpha, _, mass = sph_setup()
    W = lambda r: alpha * (3 / 16 * (r / h) ** 2 - 0.75 * (r / h) + 0.75)  # noqa: E731
    expected = mass * (W(0) + 4 * W(L0) + 4 * W(math.sqrt(2) * L0) + 4 * W(2 * L0)
                       + 8 * W(math.sqrt(5) * L0))
    rho = summation_density(lat)
    np.testing.assert_allclose(rho[lat.interior(5)], expected, rtol=1e-12)
    assert expected / RHO0 == pytest.approx(1.0500, abs=1e-4)


# ------------------------------------------------------------------ collision

E_R = 0.2  # restitution, section 10
DIST = 0.5 * L0  # collision distance, section 10
DT = 1e-3


def _collide(pos, vel, kind, distance=DIST, restitution=E_R, dt=DT):
    pos = np.array(pos, dtype=float)
    vel = np.array(vel, dtype=float)
    kind = np.asarray(kind, dtype=np.int8)
    indptr, indices = find_pairs(pos, 2 * L0)
    hits = op.collision(pos, vel, kind, indptr, indices, distance, restitution, dt)
    return pos, vel, int(hits)


def test_collision_symmetric_pair():
    # Section 3: u_i <- u_i - (1+e)/2 [(u_i - u_j).e] e for an approaching pair.
    # For equal masses the relative normal velocity becomes -e_r times its old
    # value, the tangential parts and the total momentum are unchanged, and each
    # particle is shifted by (u_new - u_old) dt.
    e = np.array([0.6, 0.8])
    t = np.array([-0.8, 0.6])
    x0 = np.array([0.05, 0.05])
    pos = [x0, x0 + 0.4 * L0 * e]
    vel = [1.5 * e + 0.3 * t, -1.5 * e + 0.3 * t]
    new_pos, new_vel, hits = _collide(pos, vel, [FLUID, FLUID])
    assert hits > 0
    rel_old = (vel[0] - vel[1]) @ e
    rel_new = (new_vel[0] - new_vel[1]) @ e
    assert rel_new == pytest.approx(-E_R * rel_old, rel=1e-13)
    np.testing.assert_allclose(new_vel @ t, [0.3, 0.3], rtol=1e-13)
    np.testing.assert_allclose(new_vel.sum(axis=0), np.sum(vel, axis=0), atol=1e-14)
    np.testing.assert_allclose(new_pos - np.array(pos), (new_vel - np.array(vel)) * DT,
                               atol=1e-16)


def test_collision_momentum_conserved_in_cluster():
    # Many simultaneous fluid-fluid contacts: every pair impulse is antisymmetric
    # (same approach speed seen from both sides), so total momentum is conserved
    # and the result does not depend on the particle order.
    rng = np.random.default_rng(11)
    n = 60
    pos = rng.uniform(0.0, 2 * L0, (n, 2))
    vel = rng.normal(size=(n, 2))
    kind = np.full(n, FLUID)
    new_pos, new_vel, hits = _collide(pos, vel, kind)
    assert hits > 10
    np.testing.assert_allclose(new_vel.sum(axis=0), vel.sum(axis=0), atol=1e-12)
    perm = rng.permutation(n)
    p_pos, p_vel, p_hits = _collide(pos[perm], vel[perm], kind)
    np.testing.assert_allclose(p_vel, new_vel[perm], atol=1e-14)
    np.testing.assert_allclose(p_pos, new_pos[perm], atol=1e-16)
    assert p_hits == hits


def test_collision_receding_tangential_and_distant_pairs_untouched():
    # Only approaching pairs closer than the collision distance are changed.
    e = np.array([1.0, 0.0])
    x0 = np.array([0.05, 0.05])
    cases = [
        ([x0, x0 + 0.4 * L0 * e], [-e, e]),  # receding
        ([x0, x0 + 0.4 * L0 * e], [[0.0, 1.0], [0.0, -1.0]]),  # purely tangential
        ([x0, x0 + 0.6 * L0 * e], [e, -e]),  # approaching but beyond 0.5 l0
    ]
    for pos, vel in cases:
        new_pos, new_vel, hits = _collide(pos, vel, [FLUID, FLUID])
        assert hits == 0
        np.testing.assert_array_equal(new_vel, np.array(vel, dtype=float))
        np.testing.assert_array_equal(new_pos, np.array(pos, dtype=float))


def test_collision_with_wall_and_dummy():
    # Fluid-wall pair (section 15: fluid-fluid and fluid-wall pairs): the wall keeps
    # u = 0 and its position; the fluid particle's normal velocity v becomes
    # v - (1+e)/2 v = (1-e)/2 v. A dummy at the same distance is ignored.
    e = np.array([0.0, -1.0])
    x0 = np.array([0.05, 0.05])
    for other in (WALL, DUMMY):
        pos = [x0, x0 + 0.3 * L0 * e]
        vel = [[0.2, -1.0], [0.0, 0.0]]
        new_pos, new_vel, hits = _collide(pos, vel, [FLUID, other])
        np.testing.assert_array_equal(new_vel[1], [0.0, 0.0])
        np.testing.assert_array_equal(new_pos[1], np.array(pos[1]))
        if other == WALL:
            assert hits == 1
            assert new_vel[0] @ e == pytest.approx(0.5 * (1 - E_R) * 1.0, rel=1e-13)
            assert new_vel[0, 0] == pytest.approx(0.2, rel=1e-13)
        else:
            assert hits == 0
            np.testing.assert_array_equal(new_vel[0], [0.2, -1.0])
