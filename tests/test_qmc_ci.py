"""The 95% confidence interval of the QMC std (lvuq.uq.qmc.std_ci95): its coverage on models with a known std.

Many independent replicates of the same check; the fraction of intervals that hold the exact std is
the coverage. The interval is asymptotic (delta method on the sample variance, distribution-free):
near 95% for independent samples once n is a few hundred; with scrambled Halton points (lvuq's QMC
role) the std is estimated better than from independent samples, so the interval is conservative.
Measured here (Ishigami, 1000-2000 replicates): iid n = 500: 0.94, n = 1000: 0.955; iid n = 50: 0.88
(too short at small n); scrambled Halton n = 50: 0.98, n = 200: 0.998.
"""

from __future__ import annotations

import math

import numpy as np

from lvuq.sweep.analytic import ishigami, ishigami_exact
from lvuq.sweep.samples import unit_points
from lvuq.uq.qmc import qmc_check, std_ci95

EXACT = math.sqrt(ishigami_exact()["variance"])


def _coverage(samples: np.ndarray, exact: float) -> float:
    return float(np.mean([lo <= exact <= hi for lo, hi in map(std_ci95, samples)]))


def test_coverage_near_95_percent_for_independent_samples():
    rng = np.random.default_rng(2026)
    replicates, n = 1500, 800
    y = ishigami(rng.uniform(-np.pi, np.pi, (replicates, n, 3)))
    cov = _coverage(y, EXACT)
    assert 0.93 <= cov <= 0.97, cov  # binomial sd of the estimate: 0.006
    g = rng.normal(3.0, 2.0, (replicates, n))  # a normal QoI: exact std 2
    assert 0.93 <= _coverage(g, 2.0) <= 0.97


def test_interval_is_conservative_for_lvuqs_scrambled_halton_qmc_samples():
    """The qmc role's points (role 2) with independent scramblings (seeds), n = 50 as in the demo."""
    replicates, n = 400, 50
    y = np.stack([ishigami(-np.pi + 2 * np.pi * unit_points("halton", 3, 2, 0, n, seed=s))
                  for s in range(replicates)])
    assert _coverage(y, EXACT) >= 0.95


def test_width_shrinks_like_one_over_sqrt_n_and_the_check_reports_it():
    rng = np.random.default_rng(5)
    widths = {}
    for n in (200, 3200):
        lo, hi = std_ci95(rng.normal(0.0, 2.0, n))
        widths[n] = hi - lo
    assert 2.5 < widths[200] / widths[3200] < 6.0  # sqrt(16) = 4
    y = rng.normal(0.0, 2.0, 400)
    r = qmc_check(y, 0.0, 2.0 * 1.10)  # a surrogate 10% too wide
    lo, hi = r["qmc_std_ci95"]
    assert lo < r["qmc_std"] < hi and r["pce_std_in_ci"] is (lo <= 2.2 <= hi)
    small = qmc_check(y[:50], 0.0, float(np.std(y[:50], ddof=1)) * 1.10)
    assert small["pce_std_in_ci"] is True  # +10% is inside the sampling error of 50 samples
