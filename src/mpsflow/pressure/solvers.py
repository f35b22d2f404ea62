"""Preconditioned Krylov solvers for the PPE (equations.md section 7).

The PPE matrix is an SPD M-matrix, so conjugate gradients is the default;
BiCGSTAB and a sparse direct solve are offered for comparison. Preconditioners:
none, Jacobi (diagonal), and smoothed-aggregation algebraic multigrid (pyamg),
whose iteration count stays nearly flat as the particle number grows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

SOLVERS: tuple[str, ...] = ("cg", "bicgstab", "direct")
_blas_limited = False


def limit_blas_threads() -> None:
    """Run BLAS single-threaded (once per process).

    The Krylov solvers call BLAS only for vector operations, which gain nothing
    from threads at PPE sizes; idle OpenBLAS threads spin and steal the cores
    from numba's parallel operator loops (measured: 2-thread step at 20k particles
    141 ms with threaded BLAS, 88 ms without).
    """
    global _blas_limited
    if not _blas_limited:
        threadpool_limits(1, user_api="blas")
        _blas_limited = True
PRECONDITIONERS: tuple[str, ...] = ("jacobi", "amg", "none")


@dataclass
class SolveResult:
    """Solution of A x = b with the work it took."""

    x: np.ndarray
    iterations: int
    residual: float  # ||b - A x|| / ||b|| (0 when b = 0)
    converged: bool


def _preconditioner(matrix: sp.csr_matrix, name: str) -> spla.LinearOperator | None:
    if name == "none":
        return None
    if name == "jacobi":
        inv_diag = 1.0 / matrix.diagonal()
        return spla.LinearOperator(matrix.shape, matvec=lambda v: inv_diag * v, dtype=float)
    if name == "amg":
        hierarchy = pyamg.smoothed_aggregation_solver(matrix, symmetry="symmetric", max_coarse=200)
        return hierarchy.aspreconditioner(cycle="V")
    raise ValueError(f"unknown preconditioner {name!r}; allowed: {', '.join(PRECONDITIONERS)}")


def solve_ppe(
    matrix: sp.csr_matrix,
    rhs: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    method: str = "cg",
    preconditioner: str = "jacobi",
    rtol: float = 1e-8,
    max_iterations: int = 2000,
) -> SolveResult:
    """Solve ``matrix @ x = rhs`` to relative residual ``rtol``, warm-started from ``x0``."""
    if method not in SOLVERS:
        raise ValueError(f"unknown solver {method!r}; allowed: {', '.join(SOLVERS)}")
    limit_blas_threads()
    n = rhs.shape[0]
    norm_b = float(np.linalg.norm(rhs))
    if n == 0 or norm_b == 0.0:
        return SolveResult(np.zeros(n), 0, 0.0, True)
    if method == "direct":
        x = spla.spsolve(matrix.tocsc(), rhs)
        residual = float(np.linalg.norm(rhs - matrix @ x)) / norm_b
        return SolveResult(x, 1, residual, bool(np.isfinite(residual)))
    iterations = 0

    def count(_: np.ndarray) -> None:
        nonlocal iterations
        iterations += 1

    krylov = spla.cg if method == "cg" else spla.bicgstab
    m = _preconditioner(matrix, preconditioner)
    x, info = krylov(
        matrix, rhs, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iterations, M=m, callback=count
    )
    residual = float(np.linalg.norm(rhs - matrix @ x)) / norm_b
    return SolveResult(x, iterations, residual, info == 0)
