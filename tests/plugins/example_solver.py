"""An example linear solver: a dense LU solve (numpy), one registered class."""

from __future__ import annotations

import numpy as np

from mpsflow.pressure import SOLVERS, LinearSolver, SolveResult
from mpsflow.pressure.solvers import Matrix


@SOLVERS.register
class DenseSolve(LinearSolver):
    """x = A^-1 b by a dense LU factorisation (numpy.linalg.solve); small systems only."""

    name = "example-dense"
    description = "dense LU solve (numpy), a test example"
    citation = "tests/plugins/example_solver.py"

    def solve(self, matrix: Matrix, rhs: np.ndarray, x0: np.ndarray | None = None
              ) -> SolveResult:
        dense = matrix.tocsr().toarray()
        x = np.linalg.solve(dense, rhs) if rhs.size else np.zeros(0)
        norm_b = float(np.linalg.norm(rhs))
        residual = float(np.linalg.norm(rhs - dense @ x)) / norm_b if norm_b else 0.0
        return SolveResult(x, 1, residual, bool(np.isfinite(residual)))
