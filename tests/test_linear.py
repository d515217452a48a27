"""The stability study's products and LU factorisations: dense routines for a matrix that is
sparse in name only, the same numbers as the sparse ones to round-off."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from sphverify import linear


def _matrix(n: int, fill: float, seed: int, dtype=float) -> sp.csr_matrix:
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=fill, random_state=rng, format="csr", dtype=float)
    return (A + n * sp.identity(n)).astype(dtype).tocsr()


def test_a_dense_product_agrees_with_the_sparse_one():
    A, B = _matrix(300, 0.5, 1), _matrix(300, 0.4, 2)
    assert linear.is_dense(A, B)
    dense = linear.product(A, B)
    sparse = (A @ B).toarray()
    assert isinstance(dense, sp.csr_matrix)
    assert np.abs(dense.toarray() - sparse).max() <= 1e-13 * np.abs(sparse).max()


def test_a_sparse_or_oversized_matrix_is_not_copied_dense():
    assert not linear.is_dense(_matrix(300, 0.01, 3))
    big = sp.identity(linear.DENSE_SIZE + 1, format="csr")
    assert not linear.is_dense(big)


@pytest.mark.parametrize("fill", [0.5, 0.005])
@pytest.mark.parametrize("trans", ["N", "T", "H"])
def test_a_factorisation_solves_as_superlu_does(fill, trans):
    A = _matrix(200, fill, 4, complex) + 1j * _matrix(200, fill, 5)
    b = np.random.default_rng(6).standard_normal((200, 2)) + 0j
    got = linear.factorized(A)(b, trans=trans)
    want = spla.splu(sp.csc_matrix(A)).solve(b, trans=trans)
    assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()


@pytest.mark.parametrize("fill", [0.5, 0.005])
def test_an_exactly_singular_matrix_raises_as_superlu_does(fill):
    A = _matrix(100, fill, 7).tolil()
    A[3, :] = 0.0
    with pytest.raises(RuntimeError, match="singular"):
        linear.factorized(A.tocsr())
