"""PCE basis, least squares, LOO and validation errors, sparse regression."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lvuq.uq.distributions import make_distribution, make_joint, to_inputs
from lvuq.uq.sparse import fit_sparse
from lvuq.uq.pce import Surrogate, basis_matrix, fit_surrogate, multi_indices, n_terms, recurrence_coefficients
from lvuq.uq.regression import fit_ols, loo_error, relative_error

MIXED = [
    {"name": "bff", "distribution": "normal", "mean": 6.6, "std": 0.99},
    {"name": "K", "distribution": "lognormal", "mean": 10.0, "std": 1.5},
    {"name": "u", "distribution": "uniform", "lower": -1.0, "upper": 2.0},
]


def test_basis_equals_chaospy_normed_expansion():
    import chaospy

    order = 3
    expansion = chaospy.generate_expansion(order, make_joint(MIXED), normed=True)
    x = to_inputs(np.random.default_rng(0).random((40, 3)), MIXED)
    mine = basis_matrix(x, multi_indices(order, 3), recurrence_coefficients(MIXED, order))
    theirs = np.asarray(expansion(*x.T)).T
    assert mine.shape == theirs.shape == (40, n_terms(order, 3))
    np.testing.assert_allclose(mine, theirs, rtol=1e-9, atol=1e-9)


def test_multi_indices_are_graded_total_degree():
    a = multi_indices(3, 16)
    assert a.shape == (969, 16) == (n_terms(3, 16), 16)
    deg = a.sum(axis=1)
    assert deg.max() == 3 and np.all(np.diff(deg) >= 0) and not a[0].any()
    assert len({tuple(r) for r in a}) == 969


def test_basis_is_orthonormal_under_the_input_distribution():
    # Monte Carlo Gram matrix of 200k samples: identity within sampling error
    x = to_inputs(np.random.default_rng(1).random((200_000, 3)), MIXED)
    psi = basis_matrix(x, multi_indices(2, 3), recurrence_coefficients(MIXED, 2))
    gram = psi.T @ psi / len(x)
    np.testing.assert_allclose(gram, np.eye(len(gram)), atol=0.05)


def test_loo_closed_form_equals_brute_force():
    inputs = MIXED
    x = to_inputs(np.random.default_rng(2).random((45, 3)), inputs)
    y = np.sin(x[:, 0]) * x[:, 1] + x[:, 2] ** 4
    psi = basis_matrix(x, multi_indices(3, 3), recurrence_coefficients(inputs, 3))
    _, loo = fit_ols(psi, y)
    res = []
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        c, *_ = np.linalg.lstsq(psi[keep], y[keep], rcond=None)
        res.append(y[i] - psi[i] @ c)
    brute = np.mean(np.square(res)) / np.var(y, ddof=1)
    assert loo == pytest.approx(brute, rel=1e-9)
    # interpolation (N_s = M) has no LOO error
    assert math.isnan(loo_error(y[:20], y[:20], np.ones(20)))


def test_validation_error_is_variance_normalised_mse():
    y = np.array([1.0, 2.0, 4.0, 7.0])
    yhat = np.array([1.5, 2.0, 3.0, 7.0])
    assert relative_error(y, yhat) == pytest.approx(np.mean((y - yhat) ** 2) / np.var(y, ddof=1))


def test_exact_polynomial_is_reproduced_and_rebuilt_from_arrays():
    rng = np.random.default_rng(3)
    x = to_inputs(rng.random((60, 3)), MIXED)
    f = lambda x: 1.0 + x[:, 0] * x[:, 1] - 0.5 * x[:, 2] ** 2 + 0.1 * x[:, 1] ** 3  # noqa: E731
    xv = to_inputs(rng.random((30, 3)), MIXED)
    s = fit_surrogate(x, f(x), MIXED, 3, x_val=xv, y_val=f(xv))
    assert s.errors["validation_error"] < 1e-20 and s.errors["loo_error"] < 1e-20
    rebuilt = Surrogate(s.multi_indices.copy(), s.coefficients.copy(), [dict(m) for m in MIXED],
                        s.order, s.n_samples)
    xt = to_inputs(rng.random((500, 3)), MIXED)
    np.testing.assert_allclose(rebuilt.evaluate(xt), f(xt), rtol=1e-9)
    np.testing.assert_array_equal(rebuilt.evaluate(xt), s.evaluate(xt))


def test_least_squares_needs_as_many_samples_as_terms():
    x = to_inputs(np.random.default_rng(4).random((10, 3)), MIXED)
    with pytest.raises(ValueError, match="needs at least"):
        fit_surrogate(x, x[:, 0], MIXED, 3)


def test_lognormal_input_has_the_mapping_mean_and_std():
    spec = MIXED[1]
    dist = make_distribution(spec)
    assert float(dist.mom(1)) == pytest.approx(10.0, rel=1e-12)
    assert math.sqrt(float(dist.mom(2)) - float(dist.mom(1)) ** 2) == pytest.approx(1.5, rel=1e-10)
    samples = to_inputs(np.random.default_rng(5).random((400_000, 1)), [spec])[:, 0]
    assert samples.mean() == pytest.approx(10.0, abs=4 * 1.5 / math.sqrt(4e5))
    assert samples.std() == pytest.approx(1.5, rel=0.01)
    # a PCE of y = K is exact at order 1: mean c_0 = 10, std |c_1| = 1.5
    x = to_inputs(np.random.default_rng(6).random((8, 3)), MIXED)
    s = fit_surrogate(x, x[:, 1], MIXED, 1)
    assert s.mean == pytest.approx(10.0, rel=1e-12)
    assert math.sqrt(s.variance) == pytest.approx(1.5, rel=1e-10)


def _sparse_problem(n, seed=7):
    d = 6
    inputs = [{"name": f"x{i}", "distribution": "uniform", "lower": -1.0, "upper": 1.0} for i in range(d)]
    alphas = multi_indices(4, d)
    x = to_inputs(np.random.default_rng(seed).random((n, d)), inputs)
    psi = basis_matrix(x, alphas, recurrence_coefficients(inputs, 4))
    c = np.zeros(len(alphas))
    support = np.array([0, 3, 17, 50, 120])
    c[support] = [1.0, 2.0, -0.5, 0.3, 0.1]
    return psi, c, support


@pytest.mark.parametrize("method", ["omp", "lars"])
def test_sparse_regression_recovers_a_sparse_polynomial_exactly(method):
    # 5 of 210 terms from 60 samples (fewer samples than terms)
    psi, c, support = _sparse_problem(60)
    assert psi.shape == (60, 210)
    sel, coef, loo, corrected = fit_sparse(psi, psi @ c, method)
    np.testing.assert_array_equal(sel, support)
    np.testing.assert_allclose(coef, c[support], atol=1e-12)
    assert loo < 1e-20 and corrected < 1e-20


def test_lar_order_on_an_orthogonal_design_is_by_coefficient_size():
    from lvuq.uq.sparse import _lar_order

    rng = np.random.default_rng(8)
    z = rng.standard_normal((50, 11))
    q, _ = np.linalg.qr(z - z.mean(axis=0))
    beta = np.array([5, -4, 3, 0.5, 2, -1, 0.1, 0.2, 7, -6])
    order = _lar_order(np.column_stack([np.ones(50), q[:, :10]]), q[:, :10] @ beta, 10)
    assert order == list(1 + np.argsort(-np.abs(beta)))


def test_omp_stops_on_a_rank_deficient_basis():
    """Two equal columns: OMP runs out of new directions and stops (it used to spin forever)."""
    rng = np.random.default_rng(3)
    psi = np.column_stack([np.ones(20), rng.normal(size=20)])
    psi = np.column_stack([psi, psi[:, 1]])
    sel, coef, loo, _ = fit_sparse(psi, 1.0 + 2.0 * psi[:, 1], "omp")
    assert sel.tolist() == [0, 1] and np.allclose(coef, [1.0, 2.0]) and loo < 1e-20
