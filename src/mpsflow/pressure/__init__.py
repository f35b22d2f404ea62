"""The pressure Poisson equation: source terms, matrix assembly and linear solvers."""

from .csr import CSRArrays
from .ppe import PPESystem, assemble_ppe
from .solvers import PRECONDITIONERS, SOLVERS, PPESolver, SolveResult, solve_ppe
from .sources import SOURCE_TERMS, SourceContext, SourceTerm, source_names

__all__ = [
    "CSRArrays",
    "PPESolver",
    "PPESystem",
    "PRECONDITIONERS",
    "SOLVERS",
    "SOURCE_TERMS",
    "SolveResult",
    "SourceContext",
    "SourceTerm",
    "assemble_ppe",
    "solve_ppe",
    "source_names",
]
