"""Linear solvers of the PPE (equations.md section 7), chosen by name.

The PPE matrix is an SPD M-matrix, so conjugate gradients is the default; BiCGSTAB
and a sparse direct solve are offered for comparison. Preconditioners: none, Jacobi
(diagonal), incomplete Cholesky without fill (IC(0), the ICCG of many MPS codes;
:mod:`mpsflow.pressure.ichol`) and classical (Ruge-Stueben) algebraic multigrid
(:mod:`mpsflow.pressure.amg`), whose iteration count stays nearly flat as the
particle number grows.

Every solver implements the :class:`LinearSolver` protocol: ``wants_dirichlet_rows``
(the assembly keeps surface particles as decoupled Dirichlet rows, so the system keeps
its size from step to step), ``solve(A, b, x0) -> SolveResult``, ``reset()`` (the
unknowns were renumbered) and ``state()`` / ``load_state()`` (what a checkpoint
stores). Krylov methods and preconditioners are registered in :data:`SOLVERS` and
:data:`PRECONDITIONERS`; :class:`SolverChoice` is the frozen choice a scheme holds.

The AMG preconditioner keeps its hierarchy from step to step (any SPD preconditioner
keeps CG exact; a stale one only costs iterations) and rebuilds it when the system size
changes, when the iteration count has grown past ``rebuild_growth`` times its value
right after the last build, when the iterations spent beyond that value, summed since
the build, reach ``rebuild_extra`` (about what a build costs, counted in iterations),
or after ``reuse_steps`` steps. The rule counts iterations, not seconds, so a run is
reproducible, and the hierarchy's arrays are the solver's state: a resumed run
continues with the same hierarchy. The matrix it was built from is not kept.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

from ..registry import Component, Registry
from ..stateful import StateError, entry
from .amg import Hierarchy, amg_cg, build_hierarchy, residual_norm, v_cycle_function
from .ichol import IncompleteCholesky
from .ppe import CSRArrays

#: A PPE matrix: scipy's CSR matrix, or the assembly's plain arrays (:class:`CSRArrays`).
Matrix = sp.csr_matrix | CSRArrays
#: What a Krylov method takes as M: an operator approximating A^-1, an AMG hierarchy, none.
Operator = spla.LinearOperator | Hierarchy | None

_blas_limited = False


def limit_blas_threads() -> None:
    """Run BLAS single-threaded (once per process).

    The Krylov solvers call BLAS only for vector operations, which gain nothing from
    threads at PPE sizes, while idle BLAS threads spin on the cores that numba's
    parallel loops need; and the coarsest AMG level's pseudo-inverse (LAPACK) rounds
    differently on more threads, which would make runs depend on the thread count.
    """
    global _blas_limited
    if not _blas_limited:
        threadpool_limits(1, user_api="blas")
        _blas_limited = True


@dataclass
class SolveResult:
    """Solution of A x = b with the work it took."""

    x: np.ndarray
    iterations: int
    residual: float  # ||b - A x|| / ||b|| (0 when b = 0)
    converged: bool


def _scipy(matrix: Matrix) -> sp.csr_matrix:
    """``matrix`` as a scipy matrix (the assembly's arrays wrapped, without a copy)."""
    return matrix.tocsr() if isinstance(matrix, CSRArrays) else matrix


# ---------------------------------------------------------------------------
# preconditioners

PRECONDITIONERS: Registry[Preconditioner] = Registry("preconditioner", "solver.preconditioner")


class Preconditioner(Component):
    """M ~ A^-1 for a Krylov method. :meth:`prepare` and :meth:`solved` bracket each
    solve of a sequence (a preconditioner may keep work between them); :meth:`operator`
    gives M for one matrix."""

    #: Whether the assembly should keep surface particles as Dirichlet rows.
    wants_dirichlet_rows: bool = False
    #: Whether :meth:`operator` reads the assembly's CSR arrays as they are (else it is
    #: given a scipy matrix).
    takes_csr_arrays: bool = False
    #: Preconditioners built to be kept across solves (a diagnostic; 0 for one remade
    #: at every solve).
    builds: int = 0

    def prepare(self, matrix: Matrix) -> None:
        """Called before each solve of a sequence with the system's matrix."""

    def operator(self, matrix: Matrix) -> Operator:
        """M for ``matrix`` (called only when the solve needs it)."""
        raise NotImplementedError

    def solved(self, result: SolveResult) -> None:
        """Called after each solve of a sequence with its result."""

    def reset(self) -> None:
        """Forget what was kept between solves (the unknowns were renumbered)."""

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore what is kept between solves (empty: nothing)."""
        return {}

    def load_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned."""
        if state:
            raise ValueError(f"preconditioner {self.name!r} keeps no state, got entries "
                             f"{', '.join(sorted(state))}")


@PRECONDITIONERS.register
class JacobiPreconditioner(Preconditioner):
    """M = diag(A)^-1."""

    name = "jacobi"
    description = "Jacobi, M = diag(A)^-1"
    citation = "Saad 2003, Iterative Methods for Sparse Linear Systems, section 10.2"

    def operator(self, matrix: Matrix) -> Operator:
        matrix = _scipy(matrix)
        inv_diag = 1.0 / matrix.diagonal()
        return spla.LinearOperator(matrix.shape, matvec=lambda v: inv_diag * v, dtype=float)


@PRECONDITIONERS.register
class IncompleteCholeskyPreconditioner(Preconditioner):
    """M = (L L^T)^-1 with L the incomplete Cholesky factor without fill, IC(0)."""

    name = "ic"
    description = "incomplete Cholesky without fill, IC(0) (ICCG)"
    citation = "Meijerink & van der Vorst 1977, Math. Comp. 31:148"

    def operator(self, matrix: Matrix) -> Operator:
        matrix = _scipy(matrix)
        if not matrix.has_sorted_indices:
            matrix = matrix.sorted_indices()
        factor = IncompleteCholesky.of(matrix.indptr, matrix.indices, matrix.data)
        return spla.LinearOperator(matrix.shape, matvec=factor.solve, dtype=float)


@PRECONDITIONERS.register
class AlgebraicMultigrid(Preconditioner):
    """One V-cycle of a Ruge-Stueben hierarchy, kept across the solves of a sequence and
    rebuilt by the rule of the module's docstring."""

    name = "amg"
    description = "Ruge-Stueben algebraic multigrid, one V-cycle (hierarchy reused across steps)"
    citation = "Ruge & Stueben 1987, in Multigrid Methods (SIAM), ch. 4; pyamg"
    wants_dirichlet_rows = True
    takes_csr_arrays = True

    def __init__(self, reuse_steps: int = 100, rebuild_growth: float = 2.0,
                 rebuild_extra: int = 25) -> None:
        self.reuse_steps = reuse_steps
        self.rebuild_growth = rebuild_growth
        self.rebuild_extra = rebuild_extra
        self.builds = 0
        self._hierarchy: Hierarchy | None = None
        self._age = 0
        self._baseline = 0  # iterations of the first solve with the current hierarchy
        self._extra = 0  # iterations beyond the baseline, summed since the build
        self._solving = False  # the solve under way uses the hierarchy

    def _build(self, matrix: Matrix) -> None:
        limit_blas_threads()  # before the first build too: reproducible pseudo-inverse
        self._hierarchy = None  # the old one goes before the new one comes
        self._hierarchy = build_hierarchy(matrix)
        self._age = 0
        self._baseline = 0
        self._extra = 0
        self.builds += 1

    def _hierarchy_for(self, matrix: Matrix) -> Hierarchy:
        """The kept hierarchy, or a new one when there is none of this size."""
        if self._hierarchy is None or int(self._hierarchy.sizes[0]) != matrix.shape[0]:
            self._build(matrix)
        assert self._hierarchy is not None
        return self._hierarchy

    def prepare(self, matrix: Matrix) -> None:
        self._solving = matrix.shape[0] > 0
        if self._solving:
            self._hierarchy_for(matrix)

    def operator(self, matrix: Matrix) -> Operator:
        return self._hierarchy_for(matrix)

    def solved(self, result: SolveResult) -> None:
        if not self._solving:  # an empty system
            return
        self._solving = False
        self._age += 1
        if self._age == 1:
            self._baseline = result.iterations
        else:
            self._extra += max(0, result.iterations - self._baseline)
        # let go of the hierarchy now, not at the next solve: a snapshot of the state
        # taken between the steps then holds none while the next one is built
        if self._age >= self.reuse_steps or (self._age > 1 and (
                not result.converged
                or result.iterations > self.rebuild_growth * max(self._baseline, 1)
                or self._extra >= self.rebuild_extra)):
            self._hierarchy = None

    def reset(self) -> None:
        self._hierarchy = None

    def state(self) -> dict[str, np.ndarray]:
        """The hierarchy's arrays (not copied) and its age; empty without a hierarchy."""
        if self._hierarchy is None:
            return {}
        return {**self._hierarchy.arrays(),
                "age": np.asarray([self._age, self._baseline, self.builds, self._extra])}

    def load_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned (empty: build on the next solve). The
        state of format-1 checkpoints, the matrix the hierarchy was built from ("data",
        "indices", "indptr", "shape"), is rebuilt."""
        self.reset()
        if not state:
            return
        if "data" in state:
            shape = tuple(int(v) for v in state["shape"])
            self._build(sp.csr_matrix((np.asarray(state["data"], dtype=np.float64),
                                       np.asarray(state["indices"]),
                                       np.asarray(state["indptr"])), shape=shape))
        else:
            self._hierarchy = Hierarchy.from_arrays(state)
        age = entry(state, "age", np.int64, (None,), low=0).tolist()
        if len(age) not in (3, 4):
            raise StateError("age", f"expected 3 or 4 counts, got {len(age)}")
        self._age, self._baseline, self.builds = age[:3]
        self._extra = age[3] if len(age) > 3 else 0  # checkpoints before rebuild_extra


@PRECONDITIONERS.register
class NoPreconditioner(Preconditioner):
    """M = I."""

    name = "none"
    description = "no preconditioner"
    citation = "Hestenes & Stiefel 1952, J. Res. Nat. Bur. Standards 49:409"

    def operator(self, matrix: Matrix) -> Operator:
        return None


# ---------------------------------------------------------------------------
# one solve, and solvers of a sequence of systems


def solve_ppe(
    matrix: Matrix,
    rhs: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    method: str = "cg",
    preconditioner: str | Preconditioner | spla.LinearOperator | Hierarchy = "jacobi",
    rtol: float = 1e-8,
    max_iterations: int = 2000,
) -> SolveResult:
    """Solve ``matrix @ x = rhs`` to relative residual ``rtol``, warm-started from ``x0``.

    ``method`` is a name of :data:`SOLVERS`; ``preconditioner`` a name of
    :data:`PRECONDITIONERS`, a :class:`Preconditioner`, a ready operator approximating
    the inverse of ``matrix`` or an AMG :class:`Hierarchy` (of this matrix or an earlier
    one of the same size). CG with a hierarchy reads the plain CSR arrays; every other
    combination works on a scipy matrix. b = 0 gives x = 0 without iterating.
    """
    SOLVERS.validate(method)
    if isinstance(preconditioner, str):
        preconditioner = PRECONDITIONERS[preconditioner]()
    limit_blas_threads()
    n = rhs.shape[0]
    norm_b = float(np.linalg.norm(rhs))
    if n == 0 or norm_b == 0.0:
        return SolveResult(np.zeros(n), 0, 0.0, True)
    if method == DirectSolve.name:
        matrix = _scipy(matrix)
        x = spla.spsolve(matrix.tocsc(), rhs)
        residual = float(np.linalg.norm(rhs - matrix @ x)) / norm_b
        return SolveResult(x, 1, residual, bool(np.isfinite(residual)))
    m = preconditioner
    if isinstance(preconditioner, Preconditioner):
        if not preconditioner.takes_csr_arrays:
            matrix = _scipy(matrix)  # once: the Krylov method below reads the same matrix
        m = preconditioner.operator(matrix)
    if isinstance(m, Hierarchy) and method == ConjugateGradient.name:
        x, iterations, converged, residual = amg_cg(matrix, rhs, x0, m, rtol, max_iterations)
        residual /= norm_b
    else:
        matrix = _scipy(matrix)
        iterations = 0

        def count(_: np.ndarray) -> None:
            nonlocal iterations
            iterations += 1

        krylov = spla.cg if method == ConjugateGradient.name else spla.bicgstab
        if isinstance(m, Hierarchy):
            m = spla.LinearOperator(matrix.shape, matvec=v_cycle_function(m, matrix),
                                    dtype=float)
        x, info = krylov(matrix, rhs, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iterations,
                         M=m, callback=count)
        converged = info == 0
        residual = residual_norm(matrix, rhs, x) / norm_b
    return SolveResult(x, iterations, residual, bool(converged and np.isfinite(residual)))


SOLVERS: Registry[LinearSolver] = Registry("linear solver", "solver.method")


class LinearSolver(Component):
    """Solves the PPE of successive steps (the protocol of the module's docstring) with a
    :class:`Preconditioner` that may keep work from one step to the next."""

    def __init__(self, preconditioner: Preconditioner, rtol: float = 1e-8,
                 max_iterations: int = 2000) -> None:
        self.preconditioner = preconditioner
        self.rtol = rtol
        self.max_iterations = max_iterations

    @property
    def wants_dirichlet_rows(self) -> bool:
        """Whether the assembly should keep surface particles as Dirichlet rows."""
        return self.preconditioner.wants_dirichlet_rows

    def solve(self, matrix: Matrix, rhs: np.ndarray, x0: np.ndarray | None = None
              ) -> SolveResult:
        """Solve ``matrix @ x = rhs`` to the solver's ``rtol``, warm-started from ``x0``."""
        self.preconditioner.prepare(matrix)
        result = solve_ppe(matrix, rhs, x0, method=self.name, preconditioner=self.preconditioner,
                           rtol=self.rtol, max_iterations=self.max_iterations)
        self.preconditioner.solved(result)
        return result

    def reset(self) -> None:
        """Forget what the preconditioner kept (the unknowns were renumbered)."""
        self.preconditioner.reset()

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this solver exactly (the preconditioner's, not copied)."""
        return self.preconditioner.state()

    def load_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned."""
        self.preconditioner.load_state(state)


@SOLVERS.register
class ConjugateGradient(LinearSolver):
    """Preconditioned conjugate gradients (the PPE matrix is SPD); compiled with AMG."""

    name = "cg"
    description = "preconditioned conjugate gradients"
    citation = "Hestenes & Stiefel 1952, J. Res. Nat. Bur. Standards 49:409"


@SOLVERS.register
class BiCGSTAB(LinearSolver):
    """Preconditioned BiCGSTAB (scipy's), for comparison with CG."""

    name = "bicgstab"
    description = "preconditioned BiCGSTAB (scipy), for comparison"
    citation = "van der Vorst 1992, SIAM J. Sci. Stat. Comput. 13:631"


@SOLVERS.register
class DirectSolve(LinearSolver):
    """Sparse LU (scipy's SuperLU), a reference for the iterative solvers; the
    preconditioner only shapes the system (its Dirichlet rows) and is never applied."""

    name = "direct"
    description = "sparse direct solve (SuperLU), a reference"
    citation = "Li 2005, ACM Trans. Math. Softw. 31:302 (SuperLU)"

    def solve(self, matrix: Matrix, rhs: np.ndarray, x0: np.ndarray | None = None
              ) -> SolveResult:
        return solve_ppe(matrix, rhs, x0, method=self.name, preconditioner=self.preconditioner,
                         rtol=self.rtol, max_iterations=self.max_iterations)


@dataclass(frozen=True)
class SolverChoice:
    """The linear solver a scheme uses: method and preconditioner (registered names),
    tolerance and iteration limit. :meth:`build` makes a fresh solver with empty state."""

    method: str = "cg"
    preconditioner: str = "jacobi"
    rtol: float = 1e-8
    max_iterations: int = 2000

    def __post_init__(self) -> None:
        SOLVERS.validate(self.method)
        PRECONDITIONERS.validate(self.preconditioner)

    def build(self) -> LinearSolver:
        """A new solver of this choice."""
        return SOLVERS[self.method](PRECONDITIONERS[self.preconditioner](), self.rtol,
                                    self.max_iterations)
