"""Right-preconditioned GMRES: the minimised residual is the true one, so it stops on the true residual."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lvuq.mechanics.krylov import right_gmres
from lvuq.mechanics.solution import default_forcing
from lvuq.mechanics.guccione import Guccione


def _system(n: int = 300, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = sp.diags([np.linspace(1.0, 100.0, n)], [0]) + sp.random(n, n, density=0.02, random_state=rng) * 2.0
    return A.tocsr(), rng.standard_normal(n)


def test_true_residual_meets_the_tolerance_asked_for():
    A, b = _system()
    d = A.diagonal()
    for rtol in (1e-1, 1e-4, 1e-10):
        x, info, it, res = right_gmres(A.dot, lambda v: v / d, b, rtol, restart=200)
        assert info == 0
        assert res == np.linalg.norm(b - A @ x) / np.linalg.norm(b)
        assert res <= rtol * (1 + 1e-6)
        assert res > rtol * 1e-3 or rtol == 1e-10  # stops near the tolerance, not far past it


def test_exact_preconditioner_needs_one_iteration():
    A, b = _system(seed=1)
    Ad = A.toarray()
    x, info, it, res = right_gmres(A.dot, lambda v: np.linalg.solve(Ad, v), b, 1e-12)
    assert (info, it) == (0, 1)
    np.testing.assert_allclose(A @ x, b, rtol=0, atol=1e-10 * np.linalg.norm(b))


def test_reports_failure_within_its_iterations():
    A, b = _system(seed=2)
    x, info, it, res = right_gmres(A.dot, lambda v: v, b, 1e-12, restart=5, cycles=2)
    assert info == 1 and it == 10
    assert np.linalg.norm(b - A @ x) < np.linalg.norm(b)  # still an improvement


def test_zero_right_hand_side():
    A, _ = _system()
    x, info, it, res = right_gmres(A.dot, lambda v: v, np.zeros(A.shape[0]), 1e-8)
    assert info == 0 and it == 0 and not x.any()


def test_default_forcing_follows_the_bulk_to_shear_ratio():
    lv = Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)
    beam = Guccione(C=2.0, K=1000.0, bff=8.0, bxx=2.0, bfx=4.0)
    assert abs(default_forcing(lv) - 0.1 / np.sqrt(10.0 / 1.1)) < 1e-12
    assert abs(default_forcing(beam) - 0.1 / np.sqrt(500.0)) < 1e-12
    assert default_forcing(Guccione(C=2.0, K=1.0, bff=8.0, bxx=2.0, bfx=4.0)) == 0.1
    assert default_forcing(object()) == 0.1
