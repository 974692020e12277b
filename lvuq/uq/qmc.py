"""Verification of a surrogate against the direct QMC samples of the model.

The QMC standard deviation is the sample std (ddof = 1) of the QoI over the
successful qmc-role samples; the relative difference is signed,
``(std_pce - std_qmc) / std_qmc``, so a positive value means the surrogate
overestimates the spread. The means are compared the same way.
"""

from __future__ import annotations

import numpy as np

__all__ = ["qmc_check"]


def qmc_check(y_qmc: np.ndarray, pce_mean: float, pce_std: float) -> dict:
    """QMC mean and std of one QoI beside the surrogate's.

    Parameters
    ----------
    y_qmc
        QoI values of the successful QMC samples (n,), NaNs ignored.
    pce_mean, pce_std
        The surrogate's mean and standard deviation.

    Returns
    -------
    ``{"n_qmc", "qmc_mean", "qmc_std", "qmc_rel_diff", "qmc_mean_rel_diff"}``;
    NaN where there are fewer than 2 samples.

    >>> r = qmc_check(np.array([1.0, 2.0, 3.0]), 2.0, 1.1)
    >>> r["qmc_std"], round(r["qmc_rel_diff"], 12)
    (1.0, 0.1)
    """
    y = np.asarray(y_qmc, dtype=float)
    y = y[np.isfinite(y)]
    nan = float("nan")
    if y.size < 2:
        return {"n_qmc": int(y.size), "qmc_mean": float(y.mean()) if y.size else nan,
                "qmc_std": nan, "qmc_rel_diff": nan, "qmc_mean_rel_diff": nan}
    mean = float(y.mean())
    std = float(y.std(ddof=1))
    return {
        "n_qmc": int(y.size),
        "qmc_mean": mean,
        "qmc_std": std,
        "qmc_rel_diff": (pce_std - std) / std if std > 0 else nan,
        "qmc_mean_rel_diff": (pce_mean - mean) / abs(mean) if mean != 0 else nan,
    }
