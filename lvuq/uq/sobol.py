"""Sobol' indices from the coefficients of a PCE on an orthonormal basis.

With y = sum_a c_a Psi_a and orthonormal Psi_a (Psi_0 = 1), the variance is
D = sum_{a != 0} c_a^2 and, with A_i = {a : a_i > 0},

    S_i   = sum_{a in A_i, a_j = 0 for j != i} c_a^2 / D     (main)
    S_i^T = sum_{a in A_i} c_a^2 / D                         (total)

(Sudret 2008). Vectorised over terms, inputs and QoIs: two boolean matrix
products.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["sobol_indices", "sobol_mapping"]


def sobol_indices(multi_indices: np.ndarray,
                  coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Main and total Sobol' indices and the variance from PCE coefficients.

    Parameters
    ----------
    multi_indices
        (terms, d) int exponents.
    coefficients
        (terms,) or (terms, q) coefficients on the orthonormal basis.

    Returns
    -------
    main (d,) or (d, q), total (d,) or (d, q), variance () or (q,).
    NaN indices where the variance is zero.

    >>> main, total, var = sobol_indices(np.array([[0, 0], [1, 0], [0, 1], [1, 1]]),
    ...                                  np.array([5.0, 1.0, 1.0, 1.0]))
    >>> main.round(4).tolist(), total.round(4).tolist(), float(var)
    ([0.3333, 0.3333], [0.6667, 0.6667], 3.0)
    """
    alpha = np.asarray(multi_indices) > 0
    c2 = np.asarray(coefficients, dtype=float) ** 2
    order = alpha.sum(axis=1)
    variance = c2[order > 0].sum(axis=0)
    only = alpha & (order == 1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        main = (only.T.astype(float) @ c2) / variance
        total = (alpha.T.astype(float) @ c2) / variance
    return main, total, variance


def sobol_mapping(names: Sequence[str], multi_indices: np.ndarray,
                  coefficients: np.ndarray) -> tuple[dict, dict]:
    """Main and total indices of one QoI as mappings input name -> index."""
    main, total, _ = sobol_indices(multi_indices, coefficients)
    return ({n: float(v) for n, v in zip(names, main)},
            {n: float(v) for n, v in zip(names, total)})
