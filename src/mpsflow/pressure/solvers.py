"""Preconditioned Krylov solvers for the PPE (equations.md section 7).

The PPE matrix is an SPD M-matrix, so conjugate gradients is the default;
BiCGSTAB and a sparse direct solve are offered for comparison. Preconditioners:
none, Jacobi (diagonal), incomplete Cholesky without fill (IC(0), the ICCG that
many MPS codes use; :mod:`mpsflow.pressure.ichol`), and classical (Ruge-Stueben)
algebraic multigrid from
pyamg, the multigrid made for M-matrices, whose iteration count stays nearly
flat as the particle number grows. The hierarchy is pyamg's, built by compiled
kernels (:mod:`mpsflow.pressure.coarsening`); the V-cycle and, for CG, every matrix
pass and vector update of the Krylov loop run in compiled, thread-parallel kernels
(:mod:`mpsflow.pressure.amg`).

An AMG hierarchy costs several solves to build, and the PPE matrix changes
little from one step to the next. :class:`PPESolver` therefore keeps the
hierarchy of an earlier step as the preconditioner of later ones (any SPD
preconditioner keeps CG exact; a stale one only costs iterations) and rebuilds
it when the system size changes, when the iteration count has grown past
``rebuild_growth`` times its value right after the last build, when the
iterations spent beyond that value, summed over the steps since the build,
reach ``rebuild_extra`` (about what a build costs, counted in CG iterations:
waiting longer pays more in iterations than a build costs; measured in the
flowing dam break at 20k particles, where a fresh hierarchy needs 8.5 iterations
and one 100 steps old 11), or after ``reuse_steps`` steps. The rule counts
iterations, not seconds, so a run is reproducible. The hierarchy's arrays are the
solver's state: a run resumed from a checkpoint continues with the same hierarchy,
and the matrix it was built from is not kept (at a million particles it is 236 MB,
the hierarchy 117 MB; keeping it raised the peak memory of the next step's assembly
by as much).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

from .amg import Hierarchy, amg_cg, build_hierarchy, residual_norm, v_cycle_function
from .ichol import IncompleteCholesky
from .ppe import CSRArrays

#: A PPE matrix: scipy's CSR matrix, or the assembly's plain arrays (:class:`CSRArrays`).
Matrix = sp.csr_matrix | CSRArrays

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
PRECONDITIONERS: tuple[str, ...] = ("jacobi", "ic", "amg", "none")


@dataclass
class SolveResult:
    """Solution of A x = b with the work it took."""

    x: np.ndarray
    iterations: int
    residual: float  # ||b - A x|| / ||b|| (0 when b = 0)
    converged: bool


def amg_operator(hierarchy: Hierarchy, matrix: sp.csr_matrix) -> spla.LinearOperator:
    """One V-cycle of ``hierarchy`` for ``matrix`` as an operator (BiCGSTAB's preconditioner)."""
    return spla.LinearOperator(matrix.shape, matvec=v_cycle_function(hierarchy, matrix),
                               dtype=float)


def _preconditioner(matrix: sp.csr_matrix, name: str) -> spla.LinearOperator | Hierarchy | None:
    if name == "none":
        return None
    if name == "jacobi":
        inv_diag = 1.0 / matrix.diagonal()
        return spla.LinearOperator(matrix.shape, matvec=lambda v: inv_diag * v, dtype=float)
    if name == "ic":
        if not matrix.has_sorted_indices:
            matrix = matrix.sorted_indices()
        factor = IncompleteCholesky.of(matrix.indptr, matrix.indices, matrix.data)
        return spla.LinearOperator(matrix.shape, matvec=factor.solve, dtype=float)
    if name == "amg":
        return build_hierarchy(matrix)
    raise ValueError(f"unknown preconditioner {name!r}; allowed: {', '.join(PRECONDITIONERS)}")


def _scipy(matrix: Matrix) -> sp.csr_matrix:
    """``matrix`` as a scipy matrix (the assembly's arrays wrapped, without a copy)."""
    return matrix.tocsr() if isinstance(matrix, CSRArrays) else matrix


def solve_ppe(
    matrix: Matrix,
    rhs: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    method: str = "cg",
    preconditioner: str | spla.LinearOperator | Hierarchy = "jacobi",
    rtol: float = 1e-8,
    max_iterations: int = 2000,
) -> SolveResult:
    """Solve ``matrix @ x = rhs`` to relative residual ``rtol``, warm-started from ``x0``.

    ``preconditioner`` is a name of PRECONDITIONERS, a ready operator
    approximating the inverse of ``matrix`` or an AMG :class:`Hierarchy` (of this
    matrix or an earlier one of the same size). CG with a hierarchy reads the plain CSR
    arrays; every other combination works on a scipy matrix.
    """
    if method not in SOLVERS:
        raise ValueError(f"unknown solver {method!r}; allowed: {', '.join(SOLVERS)}")
    limit_blas_threads()
    n = rhs.shape[0]
    norm_b = float(np.linalg.norm(rhs))
    if n == 0 or norm_b == 0.0:
        return SolveResult(np.zeros(n), 0, 0.0, True)
    if not (method == "cg" and isinstance(preconditioner, Hierarchy)):
        matrix = _scipy(matrix)
    if method == "direct":
        x = spla.spsolve(matrix.tocsc(), rhs)
        residual = float(np.linalg.norm(rhs - matrix @ x)) / norm_b
        return SolveResult(x, 1, residual, bool(np.isfinite(residual)))
    m = (_preconditioner(matrix, preconditioner) if isinstance(preconditioner, str)
         else preconditioner)
    if isinstance(m, Hierarchy) and method == "cg":
        x, iterations, converged, residual = amg_cg(matrix, rhs, x0, m, rtol, max_iterations)
        residual /= norm_b
    else:
        iterations = 0

        def count(_: np.ndarray) -> None:
            nonlocal iterations
            iterations += 1

        krylov = spla.cg if method == "cg" else spla.bicgstab
        if isinstance(m, Hierarchy):
            m = amg_operator(m, matrix)
        x, info = krylov(matrix, rhs, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iterations,
                         M=m, callback=count)
        converged = info == 0
        residual = residual_norm(matrix, rhs, x) / norm_b
    return SolveResult(x, iterations, residual, bool(converged and np.isfinite(residual)))


class PPESolver:
    """Solves the PPE of successive steps, reusing the AMG hierarchy across steps (see above).

    For the other preconditioners it is :func:`solve_ppe` with fixed options.
    """

    def __init__(self, method: str = "cg", preconditioner: str = "jacobi", rtol: float = 1e-8,
                 max_iterations: int = 2000, reuse_steps: int = 100,
                 rebuild_growth: float = 2.0, rebuild_extra: int = 25) -> None:
        if preconditioner not in PRECONDITIONERS:
            raise ValueError(f"unknown preconditioner {preconditioner!r}; "
                             f"allowed: {', '.join(PRECONDITIONERS)}")
        self.method = method
        self.preconditioner = preconditioner
        self.rtol = rtol
        self.max_iterations = max_iterations
        self.reuse_steps = reuse_steps
        self.rebuild_growth = rebuild_growth
        self.rebuild_extra = rebuild_extra
        #: Hierarchies built so far (a diagnostic).
        self.builds = 0
        self._hierarchy: Hierarchy | None = None
        self._age = 0
        self._baseline = 0  # iterations of the first solve with the current hierarchy
        self._extra = 0  # iterations beyond the baseline, summed since the build

    def reset(self) -> None:
        """Forget the hierarchy (the unknowns were renumbered); the next solve builds one."""
        self._hierarchy = None

    def _needs_build(self, matrix: Matrix) -> bool:
        return self._hierarchy is None or int(self._hierarchy.sizes[0]) != matrix.shape[0]

    def _build(self, matrix: Matrix) -> None:
        # BLAS single-threaded before the first build too: the coarsest level's
        # pseudo-inverse (LAPACK) rounds differently with more threads, and the first
        # build of a process must match every later one (reproducible runs)
        limit_blas_threads()
        self._hierarchy = None  # the old one goes before the new one comes
        self._hierarchy = build_hierarchy(matrix)
        self._age = 0
        self._baseline = 0
        self._extra = 0
        self.builds += 1

    def solve(self, matrix: Matrix, rhs: np.ndarray, x0: np.ndarray | None = None
              ) -> SolveResult:
        """Solve ``matrix @ x = rhs`` to the solver's ``rtol``, warm-started from ``x0``."""
        options = {"method": self.method, "rtol": self.rtol,
                   "max_iterations": self.max_iterations}
        if self.preconditioner != "amg" or self.method == "direct" or matrix.shape[0] == 0:
            return solve_ppe(matrix, rhs, x0, preconditioner=self.preconditioner, **options)
        if self._needs_build(matrix):
            self._build(matrix)
        assert self._hierarchy is not None
        result = solve_ppe(matrix, rhs, x0, preconditioner=self._hierarchy, **options)
        self._age += 1
        if self._age == 1:
            self._baseline = result.iterations
        else:
            self._extra += max(0, result.iterations - self._baseline)
        # let go of the hierarchy now, not at the next solve: the caller's snapshot of
        # this state (a simulation's last good state) then holds none while the next
        # one is built (at a million particles 117 MB less at that step's peak)
        if self._age >= self.reuse_steps or (self._age > 1 and (
                not result.converged
                or result.iterations > self.rebuild_growth * max(self._baseline, 1)
                or self._extra >= self.rebuild_extra)):
            self._hierarchy = None  # rebuild before the next solve
        return result

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore this solver exactly: its hierarchy's arrays (not copied)
        and its age; empty without a hierarchy."""
        if self._hierarchy is None:
            return {}
        return {**self._hierarchy.arrays(),
                "age": np.asarray([self._age, self._baseline, self.builds, self._extra])}

    def load_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned (an empty mapping: build on the next
        solve). The state of checkpoints written before the hierarchy was stored, the
        matrix it was built from ("data", "indices", "indptr", "shape"), is rebuilt."""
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
        age = [int(v) for v in state["age"]]
        self._age, self._baseline, self.builds = age[:3]
        self._extra = age[3] if len(age) > 3 else 0  # checkpoints before rebuild_extra
