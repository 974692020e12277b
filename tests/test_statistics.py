"""Statistics of a surrogate: exact moments of a known polynomial, PI95, density, rng."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lvuq.uq.distributions import to_inputs
from lvuq.uq.pce import fit_surrogate
from lvuq.uq.qmc import qmc_check
from lvuq.uq.statistics import exact_moments, sample_surrogate, surrogate_statistics

# y = x1^2 + 3 x2,  x1 ~ N(1, 0.5), x2 ~ U(0, 2).  With x1 = 1 + z/2, z ~ N(0, 1):
# x1^2 - E = z + a (z^2 - 1), a = 1/4: var 1 + 2 a^2, third moment 6a + 8a^3,
# fourth cumulant 60 a^2 + 60 a^4 + 3 - 3 (1 + 2 a^2)^2;
# 3 x2 ~ U(0, 6): mean 3, var 3, third moment 0, fourth cumulant -6/5 * 3^2.
INPUTS = [{"name": "x1", "distribution": "normal", "mean": 1.0, "std": 0.5},
          {"name": "x2", "distribution": "uniform", "lower": 0.0, "upper": 2.0}]
A = 0.25
MEAN = 1 + A + 3.0
VAR = (1 + 2 * A**2) + 3.0
SKEW = (6 * A + 8 * A**3) / VAR**1.5
KURT = (60 * A**2 + 60 * A**4 + 3 - 3 * (1 + 2 * A**2) ** 2 - 1.2 * 9) / VAR**2


def _poly(x):
    return x[:, 0] ** 2 + 3 * x[:, 1]


@pytest.fixture(scope="module")
def surrogate():
    x = to_inputs(np.random.default_rng(0).random((30, 2)), INPUTS)
    return fit_surrogate(x, _poly(x), INPUTS, 2)


def test_moments_of_a_known_polynomial_are_exact(surrogate):
    st = surrogate_statistics(surrogate, n_samples=50_000, rng=1)
    assert st["mean"] == pytest.approx(MEAN, rel=1e-12)
    assert st["std"] == pytest.approx(math.sqrt(VAR), rel=1e-12)
    assert st["cov"] == pytest.approx(math.sqrt(VAR) / MEAN, rel=1e-12)
    assert st["moments_method"] == "quadrature"
    assert st["skewness"] == pytest.approx(SKEW, rel=1e-10)
    assert st["kurtosis"] == pytest.approx(KURT, rel=1e-10)
    ex = exact_moments(surrogate)
    assert ex["variance"] == pytest.approx(VAR, rel=1e-12)


def test_sampled_moments_agree_when_quadrature_is_off(surrogate):
    st = surrogate_statistics(surrogate, n_samples=400_000, rng=2, max_quadrature=1)
    assert st["moments_method"] == "sampling"
    assert st["skewness"] == pytest.approx(SKEW, abs=0.02)
    assert st["kurtosis"] == pytest.approx(KURT, abs=0.05)


def test_pi95_and_density(surrogate):
    st = surrogate_statistics(surrogate, n_samples=200_000, rng=3)
    direct = _poly(to_inputs(np.random.default_rng(99).random((400_000, 2)), INPUTS))
    lo, hi = np.quantile(direct, [0.025, 0.975])
    assert st["pi95"][0] == pytest.approx(lo, abs=0.03)
    assert st["pi95"][1] == pytest.approx(hi, abs=0.03)
    x, pdf = np.array(st["density"]["x"]), np.array(st["density"]["pdf"])
    assert np.all(pdf >= 0)
    assert np.trapezoid(pdf, x) == pytest.approx(1.0, abs=0.01)


def test_sampling_uses_only_the_given_generator(surrogate):
    state = np.random.get_state()[1].copy()
    a = sample_surrogate(surrogate, 1000, np.random.default_rng(7))
    b = sample_surrogate(surrogate, 1000, 7)
    np.testing.assert_array_equal(a, b)
    assert np.array_equal(np.random.get_state()[1], state)
    assert not np.array_equal(a, sample_surrogate(surrogate, 1000, 8))


def test_qmc_check_relative_difference():
    y = np.array([1.0, 2.0, 3.0, np.nan])
    r = qmc_check(y, pce_mean=2.2, pce_std=0.9)
    assert r["n_qmc"] == 3 and r["qmc_std"] == pytest.approx(1.0)
    assert r["qmc_rel_diff"] == pytest.approx(-0.1)
    assert r["qmc_mean_rel_diff"] == pytest.approx(0.1)
    assert math.isnan(qmc_check(np.array([1.0]), 1.0, 1.0)["qmc_std"])
