"""Sparse or dense, by fill: the matrix products and LU factorisations of the stability study.

A particle operator whose kernel support holds most of the particles (a small domain, a wide
kernel: the hard cases' curved wall of radius ~ h) is a sparse matrix in name only. The sparse
routines then run far below the dense ones (hard-curved-wall's finest level, 1257 unknowns,
D G of the gradient and divergence 60 % filled: 23 s through scipy's sparse product, 6 SuperLU
factorisations of the heat steps 5.6 s). A matrix with at least DENSE_FILL of its entries
nonzero and at most DENSE_SIZE rows and columns goes through LAPACK/BLAS instead; the result
is the same to round-off.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["DENSE_FILL", "DENSE_SIZE", "is_dense", "product", "factorized"]

DENSE_FILL = 0.1     # nonzero fraction from which a matrix is treated as dense
DENSE_SIZE = 3000    # rows and columns up to which a dense copy is made (72 MB in float64)


def is_dense(*matrices: sp.spmatrix) -> bool:
    """Whether every one of ``matrices`` is small enough to copy and DENSE_FILL filled."""
    return all(max(A.shape) <= DENSE_SIZE and A.nnz >= DENSE_FILL * A.shape[0] * A.shape[1]
               for A in matrices)


def product(A: sp.spmatrix, B: sp.spmatrix) -> sp.csr_matrix:
    """A B as a CSR matrix, by BLAS when both factors are dense (:func:`is_dense`)."""
    if is_dense(A, B):
        return sp.csr_matrix(A.toarray() @ B.toarray())
    return (A @ B).tocsr()


def factorized(A: sp.spmatrix):
    """``solve(b, trans="N")`` with one LU factorisation of the square matrix A (``trans``:
    "N", "T" or "H", as SuperLU's); LAPACK's for a dense A, SuperLU's otherwise. An exactly
    singular A raises RuntimeError either way (SuperLU's own error)."""
    if not is_dense(A):
        return spla.splu(sp.csc_matrix(A)).solve
    with warnings.catch_warnings():           # an exact zero pivot: the error below
        warnings.simplefilter("ignore", la.LinAlgWarning)
        lu, piv = la.lu_factor(A.toarray(), check_finite=False)
    if not np.all(np.diagonal(lu)):
        raise RuntimeError("Factor is exactly singular")
    codes = {"N": 0, "T": 1, "H": 2}
    return lambda b, trans="N": la.lu_solve((lu, piv), b, trans=codes[trans],
                                            check_finite=False)
