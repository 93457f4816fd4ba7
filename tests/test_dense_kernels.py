"""The compiled small dense kernels against numpy/scipy, and their matrix forms against their
vector forms (the same operations in the same order: equal to the last bit)."""

import numpy as np
import pytest
import scipy.linalg as sla

from observer.filters import riccati
from observer.filters.riccati_kernels import measurement_flow
from observer.natural.compiled.dense_kernels import (
    cholesky_factor_solve, cholesky_lower, cholesky_solve_matrix, lower_solve, lu_factor, lu_solve, lu_solve_matrix,
    matmul, matvec,
)


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("n, k", [(1, 1), (14, 1), (14, 28), (28, 3)])
def test_lu_solves_against_numpy_and_matrix_form_equals_vector_form(n, k):
    rng = np.random.default_rng(n + k)
    a = rng.normal(size=(n, n)) + 0.5 * n * np.eye(n)
    b = rng.normal(size=(n, k))
    lu, piv, ok = lu_factor(a)
    assert ok
    x = lu_solve_matrix(lu, piv, b)
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-11, atol=1e-13)
    for col in range(k):
        np.testing.assert_array_equal(x[:, col], lu_solve(lu, piv, np.ascontiguousarray(b[:, col])))


def test_lu_factor_reports_an_exactly_zero_pivot():
    assert not lu_factor(np.array([[1.0, 2.0], [2.0, 4.0]]))[2]


@pytest.mark.parametrize("n, k", [(1, 1), (14, 1), (14, 28)])
def test_cholesky_solves_against_numpy(n, k):
    rng = np.random.default_rng(10 * n + k)
    a, b = _spd(rng, n), rng.normal(size=(n, k))
    low, ok = cholesky_lower(a)
    assert ok
    np.testing.assert_allclose(low, np.linalg.cholesky(a), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(lower_solve(low, b), sla.solve_triangular(low, b, lower=True), rtol=1e-11, atol=1e-13)
    x, ok = cholesky_solve_matrix(a, b)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-11, atol=1e-13)
    np.testing.assert_array_equal(cholesky_factor_solve(low, b), x)


def test_cholesky_of_an_indefinite_matrix_is_not_ok():
    assert not cholesky_lower(np.diag([1.0, -1.0, 2.0]))[1]
    assert not cholesky_solve_matrix(np.diag([1.0, 0.0]), np.ones((2, 1)))[1]


def test_products_against_numpy():
    rng = np.random.default_rng(3)
    a, b, x = rng.normal(size=(5, 7)), rng.normal(size=(7, 4)), rng.normal(size=7)
    a[1, 2] = a[3, 0] = 0.0                    # matmul skips zeros of A
    np.testing.assert_allclose(matmul(a, b), a @ b, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(matvec(a, x), a @ x, rtol=1e-13, atol=1e-14)
    assert matmul(np.zeros((3, 0)), np.zeros((0, 2))).shape == (3, 2)


@pytest.mark.parametrize("selection", [True, False])
def test_compiled_measurement_flow_equals_the_reference_and_is_symmetric(selection):
    """The P flow of a measurement over tau (:func:`observer.filters.riccati.measurement_flow`)."""
    rng = np.random.default_rng(5)
    n, m = 28, 14
    p = _spd(rng, n) * 1e-3
    c = np.hstack([np.eye(m), np.zeros((m, n - m))]) if selection else rng.normal(size=(m, n))
    xi = np.diag(rng.uniform(1e-8, 1e-6, size=m))
    out, ok = measurement_flow(p, c, xi, 5e-4)
    assert ok
    np.testing.assert_array_equal(out, out.T)
    reference = riccati.measurement_flow(p, c, xi, 5e-4)
    assert np.max(np.abs(out - reference)) < 1e-12 * np.max(np.abs(reference))
