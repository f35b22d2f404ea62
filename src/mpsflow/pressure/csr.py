"""The pressure package's sparse-matrix type: a matrix as its three CSR arrays.

Row i of the matrix holds the values ``data[indptr[i]:indptr[i + 1]]`` in the columns
``indices[indptr[i]:indptr[i + 1]]`` (scipy's CSR layout). The PPE assembly
(:func:`~mpsflow.pressure.ppe.assemble_ppe`, equations.md section 7) hands its matrix to
the solvers in this form, and the AMG set-up (:mod:`~mpsflow.pressure.coarsening`)
builds every level's A_l, P_l and R_l in it; the V-cycle then keeps all levels in one
stacked copy of its own (:class:`~mpsflow.pressure.amg.Hierarchy`).

Invariants: ``indptr`` has one entry per row plus one, starts at 0 and does not
decrease; every column index is below :attr:`CSRArrays.shape`'s column count; where
``has_sorted_indices`` is set, every row's columns are strictly increasing (sorted and
unique), as scipy's flag of the same name means.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class CSRArrays:
    """A sparse matrix as its CSR arrays (``indptr``, ``indices``, ``data``), not copied.

    ``columns`` is the number of columns; ``None`` (the default) makes the matrix square.
    ``has_sorted_indices`` says that every row's columns are sorted and unique (the
    default: the assembly's matrices are); False says only that they are not known to
    be (a Galerkin product's rows are not sorted). It offers the part of scipy's CSR
    interface the solvers read (``indptr``, ``indices``, ``data``, :attr:`shape`,
    ``has_sorted_indices``, :meth:`tocsr`): the step hands the solver these arrays
    rather than a scipy matrix, whose constructor (though it copies nothing) is
    interpreter work on every step; a scipy matrix is made only where one is needed.
    """

    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    columns: int | None = None
    has_sorted_indices: bool = True

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        m = self.indptr.shape[0] - 1
        return m, (m if self.columns is None else self.columns)

    def tocsr(self) -> sp.csr_matrix:
        """The scipy matrix of these arrays (sharing them, not a copy)."""
        matrix = sp.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)
        if self.has_sorted_indices:
            matrix.has_sorted_indices = True
        return matrix
