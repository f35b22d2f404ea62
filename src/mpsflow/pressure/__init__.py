"""The pressure Poisson equation: matrix assembly and linear solvers."""

from .ppe import CSRArrays, LaplacianCoefficients, PPESystem, assemble_ppe
from .solvers import (
    PRECONDITIONERS,
    SOLVERS,
    LinearSolver,
    Preconditioner,
    SolverChoice,
    SolveResult,
    solve_ppe,
)

__all__ = [
    "CSRArrays",
    "LaplacianCoefficients",
    "LinearSolver",
    "PPESystem",
    "PRECONDITIONERS",
    "Preconditioner",
    "SOLVERS",
    "SolveResult",
    "SolverChoice",
    "assemble_ppe",
    "solve_ppe",
]
