"""PPE assembly, linear solvers and source terms (equations.md sections 2, 5, 7 and 9).

Section 7: unknowns are the non-dummy, non-surface ("inner") particles; row i is
    sum_j a_ij (p_i - p_j) + (alpha_c rho0/dt^2) p_i = b_i,
a_ij = -2 V F_ij with F_ij = r W'(r)/(r^2 + eta^2) (SPH, section 5) or
a_ij = 2d/(lambda n0) w_ij (MPS, section 3); surface neighbours (p_j = 0) add to
the diagonal only; dummies take no part.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import L0, RHO0, disordered_points
from helpers import apply_v_cycle, sph_laplacian
from hypothesis import given, settings
from hypothesis import strategies as st

from mpsflow import operators as op
from mpsflow.kernels import quadratic_alpha
from mpsflow.methods import LAPLACIANS, SOURCE_TERMS, Lattice, SourceContext
from mpsflow.neighbors import find_pairs
from mpsflow.particles import DUMMY, FLUID, WALL
from mpsflow.pressure import (
    PRECONDITIONERS,
    SOLVERS,
    SolverChoice,
    assemble_ppe,
    solve_ppe,
)
from mpsflow.pressure.amg import (
    BLOCK,
    PRECONDITIONER_DTYPE,
    _diagonal,
    _fine_arrays,
    build_hierarchy,
)
from mpsflow.pressure.coarsening import INTERPOLATION
from mpsflow.pressure.ichol import IncompleteCholesky
from mpsflow.pressure.solvers import AlgebraicMultigrid, ConjugateGradient
from mpsflow.rows import unsigned

H = 1.3 * L0
ETA = 0.1 * H
DT = 1e-3
ALPHA_C = 0.45e-9  # Pa^-1, section 10
COMP = ALPHA_C * RHO0 / DT**2  # compressibility diagonal, 0.45 1/m^2


def spec_a_sph(r, dim=2):
    """a(r) = -2 V F(r), F = r W'(r)/(r^2 + eta^2), W' of section 4, V = l0^d (by hand)."""
    alpha = {2: 2.0 / (math.pi * H * H), 3: 5.0 / (4.0 * math.pi * H**3)}[dim]
    q = r / H
    if q >= 2.0:
        return 0.0
    dw = alpha / H * (3.0 / 8.0 * q - 3.0 / 4.0)
    return -2.0 * L0**dim * r * dw / (r * r + ETA * ETA)


def assemble(pos, kind, surface, laplacian="sph", re_lap=4.0 * L0, comp=COMP, radius=None,
             surface_rows=False):
    dim = pos.shape[1]
    radius = radius or max(2 * H, re_lap) * 1.0001
    lattice = Lattice(dim=dim, l0=L0, rho0=RHO0, h=H, re_pnd=2.1 * L0, re_lap=re_lap)
    component = LAPLACIANS[laplacian].from_settings({"eta": ETA / H}, L0, H)
    return assemble_ppe(
        pos, np.asarray(kind, dtype=np.int8), np.asarray(surface, dtype=bool),
        find_pairs(pos, radius), component.coefficients(lattice), diagonal=comp,
        dirichlet_rows=surface_rows,
    )


# A hand-checkable 2D configuration (units of l0):
#   0 (0,0) fluid surface   1 (1,0) fluid   2 (2,0) fluid   3 (3,0) fluid   4 (4,0) fluid surface
#   5 (2,1) dummy           6 (2,-1) wall
HAND_POS = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [2, 1], [2, -1]], float) * L0
HAND_KIND = [FLUID, FLUID, FLUID, FLUID, FLUID, DUMMY, WALL]
HAND_SURF = [True, False, False, False, True, False, False]


def hand_matrix(a1, a2, as_, a5):
    """Expected PPE matrix over unknowns (particles 1, 2, 3, 6), pair coefficients
    a1 = a(l0), a2 = a(2 l0), as_ = a(sqrt2 l0), a5 = a(sqrt5 l0); a(3 l0) = 0."""
    c = COMP
    return np.array([
        # 1: nbrs 0 (l0, surf), 2 (l0), 3 (2 l0), 6 (sqrt2); dummy 5 skipped
        [2 * a1 + a2 + as_ + c, -a1, -a2, -as_],
        # 2: nbrs 0, 4 (2 l0, surf), 1, 3, 6 (l0)
        [-a1, 3 * a1 + 2 * a2 + c, -a1, -a1],
        # 3: mirror of 1
        [-a2, -a1, 2 * a1 + a2 + as_ + c, -as_],
        # 6: nbrs 0, 4 (sqrt5, surf), 1, 3 (sqrt2), 2 (l0)
        [-as_, -a1, -as_, a1 + 2 * as_ + 2 * a5 + c],
    ])  # fmt: skip


def test_hand_checked_sph_matrix():
    # Every entry from the section 5/7 formulas evaluated by hand (1e-12 relative).
    system = assemble(HAND_POS, HAND_KIND, HAND_SURF)
    a = [spec_a_sph(f * L0) for f in (1.0, 2.0, math.sqrt(2), math.sqrt(5))]
    assert spec_a_sph(3 * L0) == 0.0  # 3 l0 > 2h = 2.6 l0
    expected = hand_matrix(*a)
    np.testing.assert_array_equal(system.rows, [1, 2, 3, 6])
    assert system.isolated == 0
    got = system.matrix.toarray()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    # sanity of the hand values: a(l0) = -2 l0^2 * l0 W'(l0) / (l0^2 + eta^2) > 0
    assert a[0] > a[2] > a[1] > a[3] > 0.0


def test_hand_checked_mps_matrix():
    # MPS Laplacian option with r_e = 2.1 l0: a_ij = 2d/(lambda n0) w_ij, w = r_e/r - 1;
    # sqrt5 l0 = 2.236 l0 > r_e -> no coupling; n0 and lambda by hand (section 3).
    re = 2.1 * L0
    ws = 2.1 / math.sqrt(2) - 1
    n0 = 4 * 1.1 + 4 * ws + 4 * 0.05
    lam = (4 * 1.1 + 8 * ws + 16 * 0.05) / n0 * L0**2
    cm = 2 * 2 / (lam * n0)
    system = assemble(HAND_POS, HAND_KIND, HAND_SURF, laplacian="mps", re_lap=re)
    expected = hand_matrix(cm * 1.1, cm * 0.05, cm * ws, 0.0)
    got = system.matrix.toarray()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


def test_unknown_laplacian_rejected():
    with pytest.raises(ValueError):
        assemble(HAND_POS, HAND_KIND, HAND_SURF, laplacian="fem")


def test_all_surface_gives_empty_system():
    system = assemble(HAND_POS, HAND_KIND, [True] * 7)
    assert system.matrix.shape == (0, 0) and system.rows.shape == (0,) and system.isolated == 0


def _disordered_tank(seed, jitter=0.3):
    """Jittered 16 x 22 block: 2 dummy rows, 2 wall rows, fluid above; surface flags
    from the PND test n < 0.97 n0 (dummies counted) plus ~5 % random extra flags."""
    rng = np.random.default_rng(seed)
    pos = disordered_points(rng, (16, 22), jitter)
    row = np.rint(pos[:, 1] / L0)
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    indptr, indices = find_pairs(pos, 4.0 * L0)
    re = 2.1 * L0
    n = op.pnd(pos, kind, indptr, indices, re)
    n0, _ = op.lattice_constants(L0, re, 2)
    surface = (kind != DUMMY) & ((n < 0.97 * n0) | (rng.uniform(size=n.shape) < 0.05))
    return pos, kind, surface


def _surface_neighbour_rows(pos, kind, surface, rows, radius):
    """Unknown indices whose particle has a surface (non-dummy) neighbour within radius."""
    indptr, indices = find_pairs(pos, radius)
    out = []
    for r, i in enumerate(rows):
        nb = indices[indptr[i] : indptr[i + 1]]
        if np.any(surface[nb] & (kind[nb] != DUMMY)):
            out.append(r)
    return np.array(out, dtype=int)


@pytest.mark.parametrize("laplacian", ["sph", "mps"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matrix_is_symmetric_m_matrix(laplacian, seed):
    # Section 7 properties on a disordered set with walls, dummies and surface
    # flags: symmetric, off-diagonals <= 0, diagonally dominant by at least the
    # compressibility term, positive definite; rows with no surface neighbour have
    # row sum exactly alpha_c rho0/dt^2 (pure Laplacian plus diagonal).
    pos, kind, surface = _disordered_tank(seed)
    system = assemble(pos, kind, surface, laplacian=laplacian)
    A = system.matrix
    assert isinstance(A, sp.csr_matrix)
    dense = A.toarray()
    scale = np.abs(dense).max()
    inner = (kind != DUMMY) & ~surface
    np.testing.assert_array_equal(system.rows, np.flatnonzero(inner))
    assert np.abs(dense - dense.T).max() <= 1e-12 * scale
    off = dense - np.diag(np.diag(dense))
    assert off.max() <= 0.0
    assert np.count_nonzero(off) > 4 * dense.shape[0]  # genuinely coupled
    margin = np.diag(dense) - np.abs(off).sum(axis=1)
    assert np.all(margin >= COMP - 1e-10 * scale)
    assert np.linalg.eigvalsh(dense).min() > 0.0
    # CSR is canonical: sorted column indices, no duplicates (has_sorted_indices is set)
    for r in range(A.shape[0]):
        cols = A.indices[A.indptr[r] : A.indptr[r + 1]]
        assert np.all(np.diff(cols) > 0)
    radius = 2 * H if laplacian == "sph" else 4.0 * L0
    touching = _surface_neighbour_rows(pos, kind, surface, system.rows, radius)
    free = np.setdiff1d(np.arange(A.shape[0]), touching)
    if system.isolated == 0:
        np.testing.assert_allclose(dense[free].sum(axis=1), COMP, atol=1e-10 * scale)
    assert np.all(margin[touching] > COMP)


@pytest.mark.parametrize("laplacian", ["sph", "mps"])
@pytest.mark.parametrize("surface_rows", [False, True])
def test_one_and_several_threads_assemble_the_same_matrix(monkeypatch, laplacian, surface_rows):
    # The assembly's second pass moves the entries in place, in one part of rows per
    # thread, the first rows of each part through a buffer; the matrices must be
    # identical, bit for bit, for any number of parts (here up to parts of a few rows,
    # whose entries all land on an earlier part's slots: buffered whole).
    from mpsflow.pressure import ppe

    pos, kind, surface = _disordered_tank(3)
    matrices = []
    for threads in (1, 2, 3, 8, 200):
        monkeypatch.setattr(ppe, "get_num_threads", lambda threads=threads: threads)
        matrices.append(assemble(pos, kind, surface, laplacian=laplacian,
                                 surface_rows=surface_rows).matrix)
    one = matrices[0]
    assert one.nnz > 5 * one.shape[0] and one.shape[0] < 4 * 200
    for several in matrices[1:]:
        for name in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(one, name), getattr(several, name))


@pytest.mark.parametrize("laplacian", ["sph", "mps"])
def test_matrix_applies_minus_laplacian(lattice2d, laplacian):
    # Consistency between assemble_ppe and the operators of sections 3 and 5: for p
    # extended by 0 on surface particles, (A p)_i = -<lap p>_i + c p_i on every
    # unknown (top two rows flagged as surface).
    lat = lattice2d
    kind = lat.kind
    surface = lat.depth_from_top() < 2
    re = 4.0 * L0
    system = assemble(lat.position, kind, surface, laplacian=laplacian, re_lap=re)
    rng = np.random.default_rng(12)
    p = np.zeros(lat.n)
    p[system.rows] = rng.normal(size=system.rows.shape[0])
    if laplacian == "sph":
        lap = sph_laplacian(lat.position, p, kind, lat.indptr, lat.indices, H,
                            quadratic_alpha(H, 2), ETA, L0**2)
    else:
        n0, lam = op.lattice_constants(L0, re, 2)
        lap = op.mps_laplacian(lat.position, p[:, None], kind, lat.indptr, lat.indices, re,
                               n0, lam)[:, 0]
    got = system.matrix @ p[system.rows]
    expected = -lap[system.rows] + COMP * p[system.rows]
    np.testing.assert_allclose(got, expected, rtol=0,
                               atol=1e-11 * np.abs(system.matrix.diagonal()).max())


def test_isolated_cluster_diagonal_doubled():
    # Section 7 safeguard (MPS-Basic): inner particles in a cluster with no surface
    # neighbour get A_ii doubled and are counted in `isolated`; off-diagonals and
    # grounded clusters (connected to a surface particle, even through a chain) are
    # unchanged.
    grounded = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], float) * L0  # 0 is surface
    floating = np.array([[20, 0], [21, 0], [22, 0]], float) * L0
    pos = np.concatenate([grounded, floating])
    kind = [FLUID] * 7
    surface = [True, False, False, False, False, False, False]
    system = assemble(pos, kind, surface)
    assert system.isolated == 3
    a1, a2 = spec_a_sph(L0), spec_a_sph(2 * L0)
    c = COMP
    expected = np.zeros((6, 6))
    # grounded chain 1-2-3: particle 3 reaches the surface only through 1 and 2
    expected[:3, :3] = [
        [2 * a1 + a2 + c, -a1, -a2],
        [-a1, 2 * a1 + a2 + c, -a1],
        [-a2, -a1, a1 + a2 + c],
    ]
    # floating cluster 20-21-22: diagonals doubled
    expected[3:, 3:] = [
        [2 * (a1 + a2 + c), -a1, -a2],
        [-a1, 2 * (2 * a1 + c), -a1],
        [-a2, -a1, 2 * (a1 + a2 + c)],
    ]
    np.testing.assert_allclose(system.matrix.toarray(), expected, rtol=1e-12,
                               atol=1e-12 * np.abs(expected).max())
    # without the floating cluster nothing is isolated
    assert assemble(grounded, kind[:4], surface[:4]).isolated == 0


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 60), st.floats(0.0, 0.15), st.floats(0.0, 0.3), st.integers(0, 2**32 - 1))
def test_floating_rows_match_connected_components(m, density, seed_fraction, seed):
    # The safeguard's breadth-first search marks exactly the rows of graph components
    # that hold no grounded row (scipy's connected components as the reference); the
    # climbing certificate that lets the assembly skip the search is never wrong: when
    # it says every row climbs to a grounded one, none floats (random heights, some tied).
    from scipy.sparse.csgraph import connected_components

    from mpsflow.pressure.ppe import _floating_rows, _unclimbed_rows

    rng = np.random.default_rng(seed)
    upper = sp.triu(sp.random(m, m, density=density, random_state=rng, format="csr"), 1)
    graph = (upper + upper.T + sp.eye(m)).tocsr()
    graph.sort_indices()
    grounded = rng.uniform(size=m) < seed_fraction
    _, labels = connected_components(graph, directed=False)
    expected = ~np.isin(labels, labels[grounded])
    got = _floating_rows(graph.indptr, graph.indices, grounded)
    assert np.array_equal(got, expected)
    rows = rng.permutation(2 * m)[:m]  # rows are particles in any order
    position = np.zeros((2 * m, 2))
    position[rows, 1] = rng.integers(0, 4, size=m)  # few heights: many ties
    if _unclimbed_rows(graph.indptr, graph.indices, grounded, position, rows) == 0:
        assert not expected.any()


def test_breadth_first_search_runs_only_without_the_climbing_certificate(monkeypatch,
                                                                       make_lattice):
    # A tank of water under a free surface (top two rows): every unknown climbs to a
    # grounded row, so the assembly skips the search. A floating cluster has no such
    # climb: the search runs and finds it (test_isolated_cluster_diagonal_doubled).
    from mpsflow.pressure import ppe

    searches = []
    search = ppe._floating_rows
    monkeypatch.setattr(ppe, "_floating_rows", lambda *a: searches.append(1) or search(*a))
    lat = make_lattice((30, 20))
    for surface_rows in (False, True):
        system = assemble(lat.position, lat.kind, lat.depth_from_top() < 2,
                          surface_rows=surface_rows)
        assert system.isolated == 0 and system.matrix.shape[0] > 400
    assert searches == []
    pos = np.array([[0, 0], [1, 0], [2, 0], [20, 0], [21, 0], [22, 0]], float) * L0
    system = assemble(pos, [FLUID] * 6, [True] + [False] * 5)
    assert searches == [1] and system.isolated == 3


# ------------------------------------------------------------------ solvers


@pytest.fixture(scope="module")
def lattice_ppe(make_lattice):
    """30 x 30 lattice PPE (SPH Laplacian, top row surface) and a manufactured solution."""
    lat = make_lattice((30, 30), radius_l0=2.65)
    surface = lat.depth_from_top() == 0
    system = assemble(lat.position, lat.kind, surface, radius=2.65 * L0)
    x, y = lat.position[system.rows].T
    # hydrostatic pressure plus a smooth and a rough part (Pa)
    x_exact = RHO0 * 9.81 * (0.29 - y) + 50.0 * np.sin(7 * x / 0.29) * np.cos(3 * y / 0.29)
    x_exact += np.random.default_rng(13).normal(0.0, 1.0, x.shape)
    return system, x_exact


CASES = [("cg", "jacobi"), ("cg", "ic"), ("cg", "amg"), ("cg", "none"), ("bicgstab", "jacobi"),
         ("bicgstab", "ic"), ("bicgstab", "amg"), ("direct", "none")]


@pytest.mark.parametrize("method, preconditioner", CASES)
def test_solver_manufactured_solution(lattice_ppe, method, preconditioner):
    # b = A x_exact; solving to rtol = 1e-10 must give ||x - x_exact||/||x_exact||
    # < 1e-6 (kappa(A) ~ 1e3 here, so the bound kappa * rtol is ~1e-7).
    system, x_exact = lattice_ppe
    b = system.matrix @ x_exact
    result = solve_ppe(system.matrix, b, method=method, preconditioner=preconditioner,
                       rtol=1e-10, max_iterations=5000)
    assert result.converged
    assert result.iterations > 0
    assert result.residual < 1e-9
    err = np.linalg.norm(result.x - x_exact) / np.linalg.norm(x_exact)
    assert err < 1e-6
    # warm start from the exact solution: nothing (or one iteration) left to do
    warm = solve_ppe(system.matrix, b, x_exact.copy(), method=method,
                     preconditioner=preconditioner, rtol=1e-10)
    assert warm.iterations <= 1
    assert np.linalg.norm(warm.x - x_exact) / np.linalg.norm(x_exact) < 1e-9


def test_amg_needs_fewer_iterations_than_jacobi(lattice_ppe):
    # Multigrid's iteration count is nearly grid-independent (solvers.py docstring);
    # on a 30 x 30 Laplacian it must beat Jacobi-CG clearly.
    system, x_exact = lattice_ppe
    b = system.matrix @ x_exact
    jac = solve_ppe(system.matrix, b, method="cg", preconditioner="jacobi", rtol=1e-10)
    amg = solve_ppe(system.matrix, b, method="cg", preconditioner="amg", rtol=1e-10)
    assert amg.iterations < 0.5 * jac.iterations


def test_incomplete_cholesky_needs_fewer_iterations_than_jacobi(lattice_ppe):
    # IC(0) clusters the spectrum far better than the diagonal; on the 30 x 30 lattice
    # Jacobi-CG takes 4x IC-CG's iterations (measured 100 and 25), multigrid 8.
    system, x_exact = lattice_ppe
    b = system.matrix @ x_exact
    its = {pc: solve_ppe(system.matrix, b, preconditioner=pc, rtol=1e-10).iterations
           for pc in ("jacobi", "ic", "amg")}
    assert its["amg"] < its["ic"] < 0.5 * its["jacobi"]


def _random_m_matrix(n: int, density: float, shift: float, seed: int) -> sp.csr_matrix:
    """A random symmetric M-matrix: non-positive off-diagonals, diagonal = the row's
    absolute off-diagonal sum plus ``shift`` > 0 (strictly diagonally dominant)."""
    rng = np.random.default_rng(seed)
    off = sp.random(n, n, density=density, random_state=rng, format="csr")
    off = -sp.triu(off, 1)
    off = (off + off.T).tocsr()
    diagonal = -np.asarray(off.sum(axis=1)).ravel() + shift
    matrix = (off + sp.diags(diagonal)).tocsr()
    matrix.sort_indices()
    return matrix


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 80), st.floats(0.0, 0.3), st.floats(1e-3, 2.0), st.integers(0, 2**32 - 1))
def test_incomplete_cholesky_reproduces_the_matrix_on_its_pattern(n, density, shift, seed):
    # IC(0) (ichol module docstring): L is lower triangular with the pattern of tril(A)
    # and a positive diagonal, and (L L^T)_ij = a_ij wherever tril(A) has an entry; for
    # an M-matrix no pivot needs replacing.
    matrix = _random_m_matrix(n, density, shift, seed)
    factor = IncompleteCholesky.of(matrix.indptr, matrix.indices, matrix.data)
    assert factor.replaced_pivots == 0
    lower = sp.csr_matrix((factor.data, factor.indices, factor.indptr), shape=matrix.shape)
    pattern = sp.tril(matrix).tocsr()
    assert (abs(lower) != 0).sum() <= pattern.nnz
    assert sp.triu(lower, 1).nnz == 0 and np.all(lower.diagonal() > 0.0)
    mask = pattern.copy()
    mask.data[:] = 1.0
    error = abs((lower @ lower.T - matrix).multiply(mask)).max()
    assert error <= 1e-12 * abs(matrix).max()
    # the preconditioner is (L L^T)^-1
    r = np.random.default_rng(seed).normal(size=n)
    np.testing.assert_allclose(lower @ (lower.T @ factor.solve(r)), r, rtol=1e-9, atol=1e-9)


def test_incomplete_cholesky_is_exact_without_fill_and_replaces_bad_pivots():
    # A tridiagonal matrix has no fill: IC(0) is its Cholesky factor, and ICCG converges
    # in one iteration.
    n = 40
    matrix = sp.diags([-np.ones(n - 1), 2.2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1],
                      format="csr")
    factor = IncompleteCholesky.of(matrix.indptr, matrix.indices, matrix.data)
    exact = np.linalg.cholesky(matrix.toarray())
    lower = sp.csr_matrix((factor.data, factor.indices, factor.indptr), shape=matrix.shape)
    np.testing.assert_allclose(lower.toarray(), exact, atol=1e-14)
    b = np.arange(1.0, n + 1.0)
    result = solve_ppe(matrix, b, preconditioner="ic", rtol=1e-12)
    assert result.converged and result.iterations == 1
    # not an M-matrix: the second pivot, 1 - 2^2, is negative and is replaced by a_22
    bad = sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    factor = IncompleteCholesky.of(bad.indptr, bad.indices, bad.data)
    assert factor.replaced_pivots == 1
    np.testing.assert_allclose(factor.data, [1.0, 2.0, 1.0])


@pytest.mark.parametrize("grid", [10, 50])  # one smoother block / many blocks
def test_compiled_v_cycle_is_spd_and_contracts(grid):
    # CG needs a symmetric positive definite preconditioner: the hybrid Gauss-Seidel
    # V-cycle of amg.py must be one (its full matrix is formed column by column), and
    # one V-cycle must remove most of the error of A x = b (measured: 8-9 % is left). With a
    # single block the sweeps are plain Gauss-Seidel: pyamg's V-cycle with the same smoothers.
    import pyamg

    a = pyamg.gallery.poisson((grid, grid), format="csr")
    n = a.shape[0]
    assert (n <= BLOCK) == (grid == 10)
    h = build_hierarchy(a, max_coarse=20)
    assert h.levels >= 3
    rng = np.random.default_rng(grid)
    if n <= BLOCK:
        m = np.column_stack([apply_v_cycle(h, a, e) for e in np.eye(n)])
        np.testing.assert_allclose(m, m.T, atol=1e-12 * np.abs(m).max())
        assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0.0
        reference = pyamg.ruge_stuben_solver(
            a, max_coarse=20, interpolation=INTERPOLATION,
            presmoother=("gauss_seidel", {"sweep": "forward"}),
            postsmoother=("gauss_seidel", {"sweep": "backward"}))
        for level in reference.levels:  # the V-cycle reads single-precision values
            for name in ("A", "P", "R"):
                if hasattr(level, name):
                    m = getattr(level, name)
                    m.data = m.data.astype(PRECONDITIONER_DTYPE).astype(np.float64)
        reference = reference.aspreconditioner(cycle="V")
        b = rng.standard_normal(n)
        np.testing.assert_allclose(apply_v_cycle(h, a, b), reference.matvec(b), rtol=1e-10)
    else:
        v, w = rng.standard_normal((2, n))
        mv, mw = apply_v_cycle(h, a, v), apply_v_cycle(h, a, w)
        assert abs(v @ mw - w @ mv) < 1e-10 * abs(v @ mw)
        assert v @ mv > 0.0 and w @ mw > 0.0
    x = rng.standard_normal(n)
    err = x - apply_v_cycle(h, a, a @ x)
    assert np.sqrt(err @ (a @ err)) < 0.15 * np.sqrt(x @ (a @ x))  # energy norm


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 60), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
def test_diagonal_arrays_match_a_direct_reading(n, density, seed):
    # the single-precision copy, inverse diagonal and lower-part ends of the V-cycle's
    # matrices (fine level: _fine_arrays, coarse levels: _diagonal) against reading them
    # off the matrix: rows without a diagonal, with a zero one, or empty get 1/a_ii = 0
    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=density, random_state=rng, format="csr")
    a.data -= 0.5
    a.setdiag(np.where(rng.uniform(size=n) < 0.3, 0.0, 1.0 + rng.uniform(size=n)))
    a = a.tocoo()
    keep = (a.row != a.col) | (a.row != n // 2)  # one diagonal entry absent altogether
    a = sp.csr_matrix((a.data[keep], (a.row[keep], a.col[keep])), shape=(n, n))
    a.sort_indices()
    ptr, idx = a.indptr.astype(np.uint64), unsigned(a.indices)
    single, inv_diag, lower_end = _fine_arrays(ptr, idx, a.data)
    diag = a.diagonal().astype(PRECONDITIONER_DTYPE).astype(np.float64)
    expected = np.divide(1.0, diag, out=np.zeros(n), where=diag != 0.0)
    starts = a.indptr[:-1]
    below = np.array([np.count_nonzero(a.indices[a.indptr[i]:a.indptr[i + 1]] < i)
                      for i in range(n)])
    assert np.array_equal(single, a.data.astype(PRECONDITIONER_DTYPE))
    assert np.array_equal(inv_diag, expected)
    assert np.array_equal(lower_end, (starts + below).astype(np.uint64))
    coarse_inv, coarse_end = _diagonal(ptr, idx, single, 0, n)
    assert np.array_equal(coarse_inv, expected) and np.array_equal(coarse_end, lower_end)


def test_v_cycle_reads_no_workspace_entry_it_has_not_written(monkeypatch):
    # The V-cycles' workspace is left uninitialised (amg._Workspace): every entry must be
    # written before it is read. Filled with NaN instead, the solve must give the result
    # of a zeroed workspace, bit for bit (one level of each kind: parallel and serial).
    import pyamg

    from mpsflow.pressure import amg

    a = pyamg.gallery.poisson((120, 120), format="csr")
    h = build_hierarchy(a, max_coarse=50)
    assert h.levels >= 4
    b = np.random.default_rng(3).standard_normal(a.shape[0])
    results = []
    make = amg._Workspace.__init__
    for fill in (0.0, np.nan):
        def init(self, hierarchy, fill=fill):
            make(self, hierarchy)
            for v in (self.xs, self.bs, self.rs, self.scratch):
                v.fill(fill)

        monkeypatch.setattr(amg._Workspace, "__init__", init)
        for threads in (1, 2):
            monkeypatch.setattr(amg, "get_num_threads", lambda threads=threads: threads)
            monkeypatch.setattr(amg, "PARALLEL_LEVEL_ROWS", int(h.sizes[2]))
            results.append(solve_ppe(a, b, preconditioner=h, rtol=1e-10))
    for got in results[2:]:
        assert got.converged and np.isfinite(got.x).all()
    for zeroed, nan in zip(results[:2], results[2:], strict=True):
        assert nan.iterations == zeroed.iterations
        np.testing.assert_array_equal(nan.x, zeroed.x)


def test_v_cycle_is_the_same_with_coarse_levels_parallel_or_serial(monkeypatch):
    # With two threads or more, coarse levels of PARALLEL_LEVEL_ROWS rows or more run as
    # parallel kernels, the others in the serial coarse cycle; both apply the same row
    # blocks in the same order, so the line between them must not change a single bit.
    import pyamg

    from mpsflow.pressure import amg

    a = pyamg.gallery.poisson((150, 150), format="csr")
    h = build_hierarchy(a, max_coarse=50)
    assert h.levels >= 4 and h.sizes[2] > BLOCK
    b = np.random.default_rng(7).standard_normal(a.shape[0])
    results, first_serial = [], []
    serial = amg._coarse_cycle

    def coarse_cycle(*args):  # records the first level the serial call handles
        first_serial.append(args[-1])
        return serial(*args)

    monkeypatch.setattr(amg, "_coarse_cycle", coarse_cycle)
    monkeypatch.setattr(amg, "get_num_threads", lambda: 2)  # the line applies then
    for rows in (10**9, int(h.sizes[2]), 1):  # all serial, level 1 and 2 parallel, all parallel
        monkeypatch.setattr(amg, "PARALLEL_LEVEL_ROWS", rows)
        results.append(apply_v_cycle(h, a, b))
    assert first_serial == [1, 3, h.levels - 1]
    for other in results[1:]:
        np.testing.assert_array_equal(other, results[0])


def test_v_cycle_of_an_earlier_hierarchy_is_still_spd(lattice_ppe):
    # A reused hierarchy smooths the current matrix on the finest level and keeps its
    # old coarse levels; the cycle must stay symmetric positive definite (amg.py), and
    # CG with it must still converge. Here the "current" matrix is a 10 % diagonal
    # rescaling of the one the hierarchy was built from.
    system, x_exact = lattice_ppe
    old = system.matrix
    n = old.shape[0]
    rng = np.random.default_rng(4)
    scale = sp.diags(1.0 + 0.1 * rng.uniform(size=n))
    new = (scale @ old @ scale).tocsr()
    h = build_hierarchy(old, max_coarse=50)
    assert h.levels >= 2
    m = np.column_stack([apply_v_cycle(h, new, e) for e in np.eye(n)])
    np.testing.assert_allclose(m, m.T, atol=1e-10 * np.abs(m).max())
    assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0.0
    result = solve_ppe(new, new @ x_exact, preconditioner=h, rtol=1e-10)
    assert result.converged and result.residual < 1e-10


def test_solver_zero_rhs_and_bad_names(lattice_ppe):
    system, _ = lattice_ppe
    m = system.matrix.shape[0]
    result = solve_ppe(system.matrix, np.zeros(m))
    assert result.iterations == 0 and result.converged and np.all(result.x == 0.0)
    assert SOLVERS.names() == ("cg", "bicgstab", "direct")
    assert PRECONDITIONERS.names() == ("jacobi", "ic", "amg", "none")
    with pytest.raises(ValueError):
        solve_ppe(system.matrix, np.ones(m), method="gmres")
    with pytest.raises(ValueError):
        solve_ppe(system.matrix, np.ones(m), preconditioner="ilu")


def test_hydrostatic_column_solution_positive():
    # Physics sanity: a lattice column at rest, top row surface, source = the
    # hydrostatic load b_i = rho0 g (constant): the solution is positive and increases
    # monotonically with depth along the centre line (M-matrix => A^-1 >= 0).
    lat_pos = np.stack(np.meshgrid(np.arange(12.0), np.arange(25.0), indexing="ij"), -1)
    pos = lat_pos.reshape(-1, 2) * L0
    surface = pos[:, 1] > 23.5 * L0
    system = assemble(pos, [FLUID] * pos.shape[0], surface)
    result = solve_ppe(system.matrix, np.full(system.rows.shape[0], RHO0 * 9.81),
                       method="direct")
    assert np.all(result.x > 0.0)
    centre = pos[system.rows, 0] == 6 * L0
    y = pos[system.rows][centre, 1]
    p = result.x[centre][np.argsort(y)]
    assert np.all(np.diff(p) < 0.0)  # higher up -> lower pressure


# ------------------------------------------------------------------ sources


@pytest.fixture(scope="module")
def source_context():
    """A 20 x 14 block: 2 dummy rows, 2 wall rows (u = 0), fluid with random u."""
    rng = np.random.default_rng(14)
    pos = disordered_points(rng, (20, 14), 0.1)
    row = np.rint(pos[:, 1] / L0)
    kind = np.where(row < 2, DUMMY, np.where(row < 4, WALL, FLUID)).astype(np.int8)
    vel = rng.normal(0.0, 0.1, pos.shape)
    vel[kind != FLUID] = 0.0
    pairs = find_pairs(pos, 2.7 * L0)
    lattice = Lattice(dim=2, l0=L0, rho0=RHO0, h=H, re_pnd=2.1 * L0, re_lap=4.0 * L0)
    assert lattice.alpha == quadratic_alpha(H, 2) and lattice.mass == RHO0 * L0**2
    rho = op.sph_density(pos, kind, *pairs, H, lattice.alpha, lattice.mass, False)
    rho[kind == DUMMY] = RHO0  # as the integrator does
    n = op.pnd(pos, kind, *pairs, lattice.re_pnd)
    return SourceContext(pos, vel, kind, rho, n, pairs, DT, lattice)


def source(name):
    """The registered source term ``name`` with its default options."""
    cls = SOURCE_TERMS[name]
    return cls.from_settings({opt.key: opt.default for _, opt in cls.options()}, L0, H)


def test_source_registry():
    assert SOURCE_TERMS.names()[:4] == ("bdaf", "ddaf", "sdaf", "pnd")
    for name, term in SOURCE_TERMS.items():
        assert term.name == name and term.citation and term.description
    with pytest.raises(ValueError, match="registered twice"):
        SOURCE_TERMS.register(SOURCE_TERMS["bdaf"])
    with pytest.raises(ValueError, match=r"numerics.source = 'ddf': unknown source term "
                       r"\(did you mean 'ddaf'\?\); allowed: bdaf, ddaf, sdaf, pnd"):
        SOURCE_TERMS["ddf"]


@pytest.mark.parametrize("name", ["bdaf", "ddaf", "sdaf", "pnd"])
def test_every_source_finite_with_zero_dummies(source_context, name):
    ctx = source_context
    out = source(name).divergence(ctx)
    assert out.shape == (ctx.position.shape[0],)
    assert np.all(np.isfinite(out))
    assert np.all(out[ctx.kind == DUMMY] == 0.0)
    assert np.any(out[ctx.kind == FLUID] != 0.0)


def test_pnd_source_formula(source_context):
    # Section 9 / sources.py: D_i = -gamma (n_i - n0)/(n0 dt), so that
    # b = -(rho0/dt) D = gamma rho0 (n - n0)/(n0 dt^2) (Koshizuka & Oka 1996).
    ctx = source_context
    n0 = op.lattice_constants(L0, 2.1 * L0, 2)[0]
    assert ctx.lattice.n0 == n0
    out = source("pnd").divergence(ctx)
    live = ctx.kind != DUMMY
    expected = -0.2 * (ctx.pnd - n0) / (n0 * DT)
    np.testing.assert_allclose(out[live], expected[live], rtol=1e-12)
    # compressed (n > n0) -> negative divergence -> positive b
    assert np.all(np.sign(out[live]) == -np.sign(ctx.pnd[live] - n0))
    np.testing.assert_allclose(source("pnd").right_hand_side(ctx, out)[live],
                               0.2 * RHO0 * (ctx.pnd - n0)[live] / (n0 * DT**2), rtol=1e-12)


@pytest.mark.parametrize("name, formula", [("bdaf", op.BDAF), ("ddaf", op.DDAF),
                                           ("sdaf", op.SDAF)])
def test_divergence_sources_dispatch(source_context, name, formula):
    # Each divergence source is exactly the operator of section 6 it is named after.
    ctx = source_context
    lat = ctx.lattice
    out = source(name).divergence(ctx)
    ref = op.divergence(ctx.position, ctx.velocity, ctx.kind, ctx.density, *ctx.kernel_pairs,
                        lat.h, lat.alpha, lat.mass, formula)
    np.testing.assert_array_equal(out, ref)
    # and they differ from each other on this set (so the dispatch test has teeth)
    others = [f for f in (op.BDAF, op.DDAF, op.SDAF) if f != formula]
    for f in others:
        alt = op.divergence(ctx.position, ctx.velocity, ctx.kind, ctx.density,
                            *ctx.kernel_pairs, lat.h, lat.alpha, lat.mass, f)
        assert np.abs(alt - ref).max() > 1e-6 * np.abs(ref).max()


@pytest.mark.parametrize("laplacian", ["sph", "mps"])
def test_surface_rows_are_decoupled_dirichlet_rows(laplacian):
    # surface_rows=True keeps one row per non-dummy particle: the inner block is the
    # matrix of surface_rows=False, surface rows hold only a positive diagonal, and
    # the solution (with b = 0 on surface rows) is the same.
    pos, kind, surface = _disordered_tank(3)
    reduced = assemble(pos, kind, surface, laplacian=laplacian)
    full = assemble(pos, kind, surface, laplacian=laplacian, surface_rows=True)
    np.testing.assert_array_equal(full.rows, np.flatnonzero(np.asarray(kind) != DUMMY))
    assert full.inner == reduced.rows.shape[0] == reduced.inner
    inner = ~np.asarray(surface)[full.rows]
    A = full.matrix.toarray()
    np.testing.assert_allclose(A[np.ix_(inner, inner)], reduced.matrix.toarray(), rtol=1e-14)
    assert np.all(A[np.ix_(~inner, inner)] == 0.0) and np.all(A[np.ix_(inner, ~inner)] == 0.0)
    d = np.diag(A)[~inner]
    assert np.all(d > 0.0) and np.count_nonzero(A[~inner]) == d.size
    b = np.where(inner, 1e4, 0.0)
    x_full = solve_ppe(full.matrix, b, method="direct").x
    x_red = solve_ppe(reduced.matrix, b[inner], method="direct").x
    np.testing.assert_allclose(x_full[inner], x_red, rtol=1e-10)
    assert np.all(x_full[~inner] == 0.0)


def test_ppe_solver_rebuilds_when_extra_iterations_add_up_to_a_build(monkeypatch):
    # The hierarchy is rebuilt once the iterations beyond the first solve's, summed since
    # the build, reach rebuild_extra (here 5), and the sum restarts with each build;
    # solve_ppe and the build are replaced by stand-ins that return scripted counts.
    import mpsflow.pressure.solvers as solvers

    script = iter([8, 9, 10, 10, 8, 8, 9, 9, 9, 9, 9, 7])
    builds_at = []

    def fake_solve(matrix, rhs, x0=None, **_):
        return solvers.SolveResult(np.zeros(rhs.shape[0]), next(script), 0.0, True)

    build = solvers.build_hierarchy

    def fake_build(matrix):
        builds_at.append(len(calls))
        return build(matrix)

    monkeypatch.setattr(solvers, "solve_ppe", fake_solve)
    monkeypatch.setattr(solvers, "build_hierarchy", fake_build)
    solver = ConjugateGradient(AlgebraicMultigrid(rebuild_extra=5, rebuild_growth=10.0))
    matrix = sp.identity(4, format="csr")
    calls: list[int] = []
    for _ in range(12):
        calls.append(1)
        solver.solve(matrix, np.ones(4))
    # build 1 at solve 1 (baseline 8): extra 1, 3, 5 -> rebuilt before solve 5;
    # build 2 at solve 5 (baseline 8): extra 0, 1, 2, 3, 4, 5 -> rebuilt before solve 12
    assert builds_at == [1, 5, 12]
    assert list(solver.state()["age"]) == [1, 7, 3, 0]  # solve 12: age 1, baseline 7, 3 builds


def test_ppe_solver_reuses_amg_hierarchy_and_restores_it(lattice_ppe):
    # The AMG-CG solver keeps one AMG hierarchy over a sequence of slowly changing matrices
    # (each solve still meets rtol), rebuilds it when the size changes or after
    # reuse_steps solves, and load_state(state()) reproduces the next solve bit for bit.
    system, x_exact = lattice_ppe
    solver = ConjugateGradient(AlgebraicMultigrid(reuse_steps=5), rtol=1e-10)
    rng = np.random.default_rng(2)
    for _ in range(7):
        scale = sp.diags(1.0 + 0.02 * rng.uniform(size=system.matrix.shape[0]))
        matrix = (scale @ system.matrix @ scale).tocsr()  # still SPD, a "later step"
        result = solver.solve(matrix, matrix @ x_exact)
        assert result.converged and result.residual < 1e-10
        assert np.linalg.norm(result.x - x_exact) / np.linalg.norm(x_exact) < 1e-6
    assert solver.preconditioner.builds == 2  # built at solve 1, rebuilt at solve 6 (reuse 5)
    twin = ConjugateGradient(AlgebraicMultigrid(reuse_steps=5), rtol=1e-10)
    twin.load_state(solver.state())
    assert (twin.preconditioner.builds
            == solver.preconditioner.builds)
    b = system.matrix @ x_exact
    assert np.array_equal(twin.solve(system.matrix, b).x, solver.solve(system.matrix, b).x)
    smaller = system.matrix[:-3, :-3].tocsr()
    solver.solve(smaller, smaller @ x_exact[:-3])
    assert solver.preconditioner.builds == 3  # size changed
    jacobi = SolverChoice("cg", "jacobi").build()
    assert jacobi.state() == {} and jacobi.solve(smaller, smaller @ x_exact[:-3]).converged
    assert solver.wants_dirichlet_rows and not jacobi.wants_dirichlet_rows
    with pytest.raises(ValueError, match=r"solver.preconditioner = 'ilu': unknown "
                       r"preconditioner; allowed: jacobi, ic, amg, none"):
        SolverChoice("cg", "ilu")


def test_ppe_solver_keeps_hierarchy_not_matrix_and_reads_legacy_state(lattice_ppe):
    # The solver's state is its hierarchy: the matrix it was built from is let go (it
    # would double the assembly's peak memory), a restored twin holds the same arrays,
    # and the state of older checkpoints (the matrix) is rebuilt into the same hierarchy.
    system, x_exact = lattice_ppe
    solver = ConjugateGradient(AlgebraicMultigrid(), rtol=1e-10)
    matrix = system.matrix.copy()
    solver.solve(matrix, matrix @ x_exact)
    gone = weakref.ref(matrix)
    del matrix
    assert gone() is None
    state = solver.state()
    fresh = build_hierarchy(system.matrix).arrays()
    legacy = {"data": system.matrix.data, "indices": system.matrix.indices,
              "indptr": system.matrix.indptr, "shape": np.asarray(system.matrix.shape),
              "age": state["age"]}
    for source in (state, legacy):
        twin = ConjugateGradient(AlgebraicMultigrid(), rtol=1e-10)
        twin.load_state(source)
        restored = twin.state()
        assert restored.keys() == state.keys()
        for name, array in fresh.items():
            assert restored[name].dtype == array.dtype and np.array_equal(restored[name], array)
        assert list(restored["age"]) == list(state["age"])
    # a hierarchy due for a rebuild is let go at once (a snapshot of the state then
    # holds none while the next one is built)
    short = ConjugateGradient(AlgebraicMultigrid(reuse_steps=1), rtol=1e-10)
    short.solve(system.matrix, system.matrix @ x_exact)
    assert short.state() == {} and short.preconditioner.builds == 1
    short.solve(system.matrix, system.matrix @ x_exact)
    assert short.preconditioner.builds == 2
    with pytest.raises(ValueError, match="missing arrays a_ptr"):
        SolverChoice("cg", "amg").build().load_state(
            {k: v for k, v in state.items() if k != "a_ptr"})
