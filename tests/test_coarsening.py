"""The compiled Ruge-Stueben set-up builds pyamg's hierarchy bit for bit (equations.md
section 7; :mod:`mpsflow.pressure.coarsening`).

Every level's A, P and R must have pyamg's pointers, column order and values exactly:
the V-cycle of the flattened hierarchy is then the one pyamg's solver would apply, and
a run gives the same pressures as with pyamg's own set-up.
"""

from __future__ import annotations

import numpy as np
import pyamg
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from test_ppe import _disordered_tank, assemble

from mpsflow.pressure.coarsening import INTERPOLATION, ruge_stuben_levels


def assert_same_levels(matrix: sp.csr_matrix, max_coarse: int) -> int:
    """Compare ruge_stuben_levels with pyamg's levels of ``matrix``; returns the count."""
    reference = pyamg.ruge_stuben_solver(sp.csr_matrix(matrix), max_coarse=max_coarse,
                                         interpolation=INTERPOLATION).levels
    levels = ruge_stuben_levels(matrix.indptr, matrix.indices, matrix.data, max_coarse)
    assert len(levels) == len(reference)
    for number, (got, ref) in enumerate(zip(levels, reference, strict=True)):
        for name in ("A", "P", "R"):
            mine = getattr(got, name)
            if not hasattr(ref, name):
                assert mine is None, (number, name)
                continue
            theirs = getattr(ref, name)
            assert mine.shape == theirs.shape, (number, name)
            for part in ("indptr", "indices", "data"):
                np.testing.assert_array_equal(getattr(mine, part), getattr(theirs, part),
                                              err_msg=f"level {number}, {name}.{part}")
    return len(levels)


@pytest.mark.parametrize("stencil", ["5-point", "9-point"])
def test_lattice_laplacians(stencil):
    if stencil == "5-point":
        a = pyamg.gallery.poisson((40, 40), format="csr")
    else:
        stencil_values = -np.ones((3, 3))
        stencil_values[1, 1] = 8.0
        a = pyamg.gallery.stencil_grid(stencil_values, (40, 40), format="csr")
    assert assert_same_levels(a, 20) >= 4


@pytest.mark.parametrize("surface_rows", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_ppe_matrices_of_a_disordered_tank(seed, surface_rows):
    # the PPE matrix of the assembly (sorted rows), with its Dirichlet rows (identity rows
    # the splitting makes fine points) or without
    pos, kind, surface = _disordered_tank(seed)
    matrix = assemble(pos, kind, surface, surface_rows=surface_rows).matrix
    assert matrix.has_sorted_indices
    assert assert_same_levels(matrix, 10) >= 3


@settings(max_examples=40, deadline=None)
@given(st.integers(5, 120), st.floats(0.02, 0.4), st.integers(0, 2**32 - 1))
def test_random_m_matrices_with_unsorted_rows(m, density, seed):
    # symmetric M-matrices of random graphs (isolated points, zero-free rows, repeated
    # weights that tie the strength test), columns shuffled within rows: pyamg then takes
    # its kernels' paths for matrices not in canonical format at the finest level too
    rng = np.random.default_rng(seed)
    upper = sp.random(m, m, density=density, random_state=rng, format="csr",
                      data_rvs=lambda k: rng.choice([0.5, 1.0, 2.0, 1e-3], size=k))
    weights = sp.triu(upper + upper.T, k=1)
    weights = (weights + weights.T).tocsr()
    diagonal = np.asarray(weights.sum(axis=1)).ravel() * rng.uniform(1.0, 1.5, m) + 1e-2
    matrix = (sp.diags(diagonal) - weights).tocsr()
    matrix.sort_indices()
    order = np.concatenate([lo + rng.permutation(hi - lo) for lo, hi
                            in zip(matrix.indptr[:-1], matrix.indptr[1:], strict=True)])
    shuffled = sp.csr_matrix((matrix.data[order], matrix.indices[order], matrix.indptr),
                             shape=matrix.shape)
    assert_same_levels(shuffled, 4)


def test_a_matrix_without_connections_is_one_level():
    # every point is fine (no strong connections): pyamg stops at the finest level
    diagonal = sp.identity(50, format="csr")
    assert assert_same_levels(diagonal, 10) == 1
