"""Multi-fidelity PCE by additive correction: a cheap model's surrogate plus a low-order PCE of the discrepancy.

A study of the expensive model (e.g. P2 elements) with few samples is
analysed as ``S = S_lo + S_delta``: ``S_lo`` the chosen surrogate of a study
of the cheap model (e.g. P1, many samples) on the same inputs, ``S_delta`` a
PCE of ``delta(x) = y_hi(x) - y_lo(x)`` fitted (and chosen among the
design's candidates) on the expensive study's collocation samples. Where the
cheap study holds a sample at the same input values, ``y_lo`` is that sample
(the discrepancy then carries no surrogate error of ``S_lo``), elsewhere
``S_lo(x)``. Both PCEs are in the inputs' orthonormal basis, so ``S`` is
their coefficient sum on the union of the multi-indices and its mean,
variance and Sobol indices follow as for any PCE. Its validation error is
measured against the expensive model's own validation samples; its
leave-one-out error is that of ``S_delta`` (the residuals are the same, the
cheap part being fixed) normalised by the variance of ``y_hi``.

This is the additive correction of multi-fidelity PCE (e.g. Ng & Eldred
2012, "Multifidelity uncertainty quantification using non-intrusive
polynomial chaos and stochastic collocation"): it pays when the discrepancy
is smoother than the QoI, as a discretisation error usually is.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lvuq.uq.pce import Surrogate
from lvuq.uq.regression import relative_error
from lvuq.uq.selection import StudyData

__all__ = ["add_surrogates", "combined_errors", "discrepancy", "low_at", "same_inputs"]


def same_inputs(a: list, b: list) -> bool:
    """Whether two input lists have the same names and distributions (within 1e-12)."""
    if [s["name"] for s in a] != [s["name"] for s in b]:
        return False
    for s, t in zip(a, b):
        if set(s) != set(t) or s.get("distribution") != t.get("distribution"):
            return False
        for k in s:
            if k not in ("name", "distribution") and not np.isclose(float(s[k]), float(t[k]), rtol=1e-12, atol=0):
                return False
    return True


def add_surrogates(lo: Surrogate, delta: Surrogate, errors: dict | None = None) -> Surrogate:
    """``lo + delta`` on the union of their multi-indices (same inputs, same basis).

    >>> x = [{"name": "a", "distribution": "normal", "mean": 0.0, "std": 1.0}]
    >>> s = add_surrogates(Surrogate([[0], [1]], [1.0, 2.0], x, 1, 10), Surrogate([[0], [2]], [0.5, 0.1], x, 2, 5))
    >>> s.multi_indices.ravel().tolist(), s.coefficients.tolist(), s.order, s.n_samples
    ([0, 1, 2], [1.5, 2.0, 0.1], 2, 5)
    """
    if not same_inputs(lo.inputs, delta.inputs):
        raise ValueError("add_surrogates: the surrogates have different inputs")
    rows = {tuple(a): c for a, c in zip(lo.multi_indices.tolist(), lo.coefficients)}
    for a, c in zip(delta.multi_indices.tolist(), delta.coefficients):
        rows[tuple(a)] = rows.get(tuple(a), 0.0) + c
    keys = sorted(rows, key=lambda a: (sum(a), tuple(-v for v in a)))
    return Surrogate(np.array(keys, dtype=np.int64).reshape(len(keys), -1), np.array([rows[a] for a in keys]),
                     list(delta.inputs), max(lo.order, delta.order), delta.n_samples,
                     dict(errors or {}), f"{delta.method}+low-fidelity")


def low_at(x: np.ndarray, lo_x: np.ndarray, lo_y: np.ndarray, lo_usable: np.ndarray,
           surrogates: list[Surrogate]) -> tuple[np.ndarray, np.ndarray]:
    """The cheap model at ``x`` (n, d): its sample at equal input values, else its surrogate.

    Returns ``(y_lo (n, q), from_sample (n,) bool)``; inputs count as equal
    within 1e-12 relative (the stored values of one nested sequence are bit-equal).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    y = np.column_stack([s.evaluate(x) for s in surrogates]) if len(x) else np.empty((0, len(surrogates)))
    found = np.zeros(len(x), dtype=bool)
    rows = {tuple(np.round(r, 12)): i for i, r in enumerate(np.asarray(lo_x)) if lo_usable[i]}
    for i, r in enumerate(x):
        j = rows.get(tuple(np.round(r, 12)))
        if j is not None and np.allclose(lo_x[j], r, rtol=1e-12, atol=0):
            y[i], found[i] = lo_y[j], True
    return y, found


def discrepancy(data: StudyData, y_lo: np.ndarray) -> StudyData:
    """The study's samples with every QoI replaced by ``y_hi - y_lo`` (same roles, design and candidates)."""
    return dataclasses.replace(data, y=np.asarray(data.y, dtype=float) - y_lo)


def combined_errors(data: StudyData, delta_data: StudyData, k: int, combined: Surrogate, delta: Surrogate) -> dict:
    """``validation_error`` of the combined surrogate on the expensive model's validation samples and
    ``loo_error``: the discrepancy fit's LOO residuals (those of the combined surrogate too) over the
    variance of the expensive QoI, i.e. its LOO error times var(delta) / var(y_hi)."""
    usable = data.usable
    val = data.validation & usable
    out = {"validation_error": float("nan"), "loo_error": float("nan")}
    if val.sum() >= 2:
        out["validation_error"] = float(relative_error(data.y[val, k][:, None],
                                                       combined.evaluate(data.x[val])[:, None])[0])
    rows = np.flatnonzero(data.collocation & usable)
    col = rows[np.argsort(data.collocation_index[rows], kind="stable")][:delta.n_samples]  # the rows of the fit
    loo = delta.errors.get("loo_error")
    if loo is not None and np.isfinite(loo) and col.size >= 2:
        var_hi = float(np.var(data.y[col, k], ddof=1))
        if var_hi > 0:
            out["loo_error"] = float(loo) * float(np.var(delta_data.y[col, k], ddof=1)) / var_hi
    return out
