"""Statistics of a QoI from its PCE surrogate.

- mean = c_0 and std = sqrt(sum_{a != 0} c_a^2): exact for the surrogate.
- skewness and (excess, Fisher: normal = 0) kurtosis: exact, by a tensor Gauss
  rule of 2N + 1 points per input (exact for the degree-4N integrand
  (y - mean)^4) when that grid has at most ``max_quadrature`` points; from the
  surrogate samples otherwise (``moments_method`` says which).
- 95% prediction interval: the 2.5% and 97.5% quantiles of ``n_samples``
  surrogate samples, inputs drawn by inverse CDF from the uniforms of a numpy
  Generator (never the global random state).
- density: a Gaussian kernel density estimate of (at most 20,000 of) those
  samples on a grid, Scott's bandwidth: scipy's ``gaussian_kde`` in numpy
  (equal to it to rounding, tested), so that an analysis does not import
  scipy.stats (a second of CPU).

A surrogate without coefficients (the Gaussian-process emulator's posterior
mean) has every statistic from its samples (:func:`sampled_statistics`).
"""

from __future__ import annotations

import logging

import numpy as np

from lvuq.uq.pce import Surrogate, gauss_rule

__all__ = ["exact_moments", "gaussian_kde", "sample_surrogate", "sampled_statistics", "surrogate_statistics"]

log = logging.getLogger(__name__)


def sample_surrogate(surrogate: Surrogate, n: int, rng=None) -> np.ndarray:
    """n surrogate values at inputs drawn from the input distributions.

    Parameters
    ----------
    rng
        numpy Generator or seed (``numpy.random.default_rng(rng)``).
    """
    from lvuq.uq.distributions import to_inputs

    rng = np.random.default_rng(rng)
    u = rng.random((int(n), len(surrogate.inputs)))
    u = np.clip(u, 2.0**-53, 1.0 - 2.0**-53)  # Generator.random() may return exactly 0
    return surrogate.evaluate(to_inputs(u, surrogate.inputs))


def exact_moments(surrogate: Surrogate, max_points: int = 200_000) -> dict | None:
    """Mean, variance, skewness and excess kurtosis of the surrogate by tensor
    Gauss quadrature; None when the grid would exceed ``max_points``.

    Only the inputs that appear in some term are integrated (the others
    do not change the moments).
    """
    alphas = surrogate.multi_indices
    used = np.flatnonzero(alphas.any(axis=0))
    mean = surrogate.mean
    if used.size == 0:
        return {"mean": mean, "variance": 0.0, "skewness": float("nan"),
                "kurtosis": float("nan")}
    n_pts = [2 * int(alphas[:, j].max()) + 1 for j in used]
    if np.prod(np.array(n_pts, dtype=float)) > max_points:
        return None
    rec = surrogate.recurrence(max(n_pts))
    nodes, weights = gauss_rule(rec[:, used], n_pts)
    grid = np.stack([g.ravel() for g in np.meshgrid(*nodes, indexing="ij")], axis=1)
    w = np.prod(np.stack([g.ravel() for g in np.meshgrid(*weights, indexing="ij")], axis=1), axis=1)
    x = np.zeros((grid.shape[0], len(surrogate.inputs)))
    x[:, used] = grid
    # unused inputs: any value works, the terms do not depend on them
    for j in set(range(x.shape[1])) - set(used.tolist()):
        x[:, j] = float(rec[0, j, 0])
    y = surrogate.evaluate(x) - mean
    var = float(w @ y**2)
    out = {"mean": mean, "variance": var}
    if var <= 0:
        out.update(skewness=float("nan"), kurtosis=float("nan"))
    else:
        out.update(skewness=float(w @ y**3) / var**1.5, kurtosis=float(w @ y**4) / var**2 - 3.0)
    return out


def surrogate_statistics(surrogate: Surrogate, n_samples: int = 100_000, rng=None,
                         density_points: int = 128, max_quadrature: int = 200_000) -> dict:
    """Statistics of one QoI from its surrogate.

    Returns
    -------
    dict with ``mean``, ``std``, ``cov`` (``std / |mean|``), ``pi95`` [low, high],
    ``skewness``, ``kurtosis`` (excess), ``moments_method`` ("quadrature" or
    "sampling"), ``n_surrogate_samples`` and ``density`` {"x": [...], "pdf": [...]}.
    """
    mean = surrogate.mean
    std = float(np.sqrt(surrogate.variance))
    samples = sample_surrogate(surrogate, n_samples, rng)
    exact = exact_moments(surrogate, max_quadrature)
    if exact is not None:
        skew, kurt, how = exact["skewness"], exact["kurtosis"], "quadrature"
    else:
        skew, kurt = _sample_moments(samples)
        how = "sampling"
    lo, hi = np.quantile(samples, [0.025, 0.975])
    out = {
        "mean": mean,
        "std": std,
        "cov": std / abs(mean) if mean != 0 else float("nan"),
        "pi95": [float(lo), float(hi)],
        "skewness": skew,
        "kurtosis": kurt,
        "moments_method": how,
        "n_surrogate_samples": int(n_samples),
    }
    out["density"] = _density(samples, density_points)
    return out


def sampled_statistics(surrogate, n_samples: int = 100_000, rng=None, density_points: int = 128) -> dict:
    """The statistics of :func:`surrogate_statistics`, every one from ``n_samples`` surrogate samples.

    ``surrogate`` is any object with ``inputs`` and ``evaluate(x (n, d)) -> (n,)``;
    ``moments_method`` is "sampling", std with ddof = 1.
    """
    samples = sample_surrogate(surrogate, n_samples, rng)
    mean, std = float(samples.mean()), float(samples.std(ddof=1))
    lo, hi = np.quantile(samples, [0.025, 0.975])
    skew, kurt = _sample_moments(samples)
    return {"mean": mean, "std": std, "cov": std / abs(mean) if mean != 0 else float("nan"),
            "pi95": [float(lo), float(hi)], "skewness": skew, "kurtosis": kurt, "moments_method": "sampling",
            "n_surrogate_samples": int(n_samples), "density": _density(samples, density_points)}


def _sample_moments(x: np.ndarray) -> tuple[float, float]:
    """Skewness and excess kurtosis of samples, biased (scipy.stats' ``skew`` and ``kurtosis`` defaults).

    >>> s, k = _sample_moments(np.array([0.0, 0.0, 0.0, 3.0]))
    >>> round(s, 6), round(k, 6)
    (1.154701, -0.666667)
    """
    d = np.asarray(x, dtype=float) - np.mean(x)
    m2 = float(np.mean(d * d))
    if m2 <= 0.0:
        return float("nan"), float("nan")
    return float(np.mean(d**3)) / m2**1.5, float(np.mean(d**4)) / m2**2 - 3.0


def gaussian_kde(samples: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Gaussian kernel density estimate of 1-D ``samples`` (n,) at ``grid`` (m,), Scott's bandwidth
    ``std n^(-1/5)`` (ddof 1): scipy.stats.gaussian_kde(samples)(grid).

    >>> pdf = gaussian_kde(np.array([-1.0, 1.0]), np.array([0.0]))
    >>> h2 = 2.0 * 2.0**-0.4  # (std n^(-1/5))^2, std^2 = 2
    >>> bool(np.isclose(pdf[0], np.exp(-0.5 / h2) / np.sqrt(2 * np.pi * h2)))
    True
    """
    x = np.asarray(samples, dtype=float).ravel()
    var = float(np.var(x, ddof=1)) if x.size > 1 else 0.0
    if not var > 0.0:
        raise np.linalg.LinAlgError("the samples have no spread: no density")
    h = float(np.sqrt(var)) * float(np.power(float(x.size), -1.0 / 5.0))
    xs, gs = x / h, np.asarray(grid, dtype=float) / h
    norm = (2.0 * np.pi) ** -0.5 / h / x.size
    out = np.empty(gs.size)
    step = max(1, 4_000_000 // max(x.size, 1))  # ~32 MB blocks
    for lo in range(0, gs.size, step):
        r = xs[:, None] - gs[None, lo:lo + step]
        out[lo:lo + step] = np.exp(-0.5 * r * r).sum(axis=0) * norm
    return out


def _density(samples: np.ndarray, n_points: int) -> dict:
    sub = samples[:20_000]
    lo, hi = float(samples.min()), float(samples.max())
    if not np.isfinite(lo) or hi - lo <= 1e-14 * max(1.0, abs(hi)):
        return {"x": [lo], "pdf": [float("nan")]}
    pad = 0.05 * (hi - lo)
    grid = np.linspace(lo - pad, hi + pad, n_points)
    try:
        pdf = gaussian_kde(sub, grid)
    except np.linalg.LinAlgError:  # degenerate samples
        pdf = np.full_like(grid, np.nan)
    return {"x": grid.tolist(), "pdf": pdf.tolist()}
