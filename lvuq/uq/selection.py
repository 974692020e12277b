"""Model selection: fit every (order, oversampling) pair of a study's design.

The collocation samples form one nested sequence; the candidate (N, r) uses
those with ``role_index < r * M(N, d)`` whose status is ok and whose QoIs are
finite ("usable"). Failed samples are masked and counted per candidate. A
least-squares candidate with fewer usable samples than terms is skipped with a
note; sparse candidates (OMP/LARS) need only 3 samples.

The chosen candidate per QoI has the smallest validation error (held-out
validation samples, :func:`lvuq.uq.pce.relative_error`); without validation
samples the smallest LOO error. Candidates whose criterion is undefined (NaN:
e.g. the LOO error of an interpolating fit with N_s = M) rank last; if no
candidate has a finite criterion, the one with the most samples (then the
highest order) is chosen. Every candidate's errors are recorded.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Sequence

import numpy as np

from lvuq.errors import AnalysisError
from lvuq.uq.pce import (Surrogate, basis_matrix, collocation_count, multi_indices, n_terms,
                         recurrence_coefficients)
from lvuq.uq.regression import fit_ols, relative_error
from lvuq.uq.sparse import fit_sparse

__all__ = ["StudyData", "select_surrogates"]

log = logging.getLogger(__name__)

@dataclasses.dataclass
class StudyData:
    """The samples of one study as numpy arrays, in the roles of the analysis.

    Attributes
    ----------
    x
        Inputs (n, d).
    y
        QoIs (n, q), NaN where not done or failed.
    usable
        (n,) bool: the sample was computed and every QoI is finite.
    collocation_index
        (n,) int: position in the nested collocation sequence, -1 for the
        samples of other roles.
    validation, qmc
        (n,) bool: held-out validation samples, direct QMC samples.
    inputs
        Input mappings (:mod:`lvuq.uq.distributions`) in column order.
    qois
        QoI names in column order.
    orders, oversampling
        The design's candidate orders N and ratios r.
    name
        Study name (for messages).
    """

    x: np.ndarray
    y: np.ndarray
    usable: np.ndarray
    collocation_index: np.ndarray
    validation: np.ndarray
    qmc: np.ndarray
    inputs: list
    qois: list
    orders: Sequence[int]
    oversampling: Sequence[float]
    name: str = ""

    def __post_init__(self):
        n = len(self.collocation_index)
        self.x = np.asarray(self.x, dtype=float).reshape(n, -1)
        self.y = np.asarray(self.y, dtype=float).reshape(n, -1)
        self.usable = np.asarray(self.usable, dtype=bool) & np.all(np.isfinite(self.y), axis=1)
        self.collocation_index = np.asarray(self.collocation_index).astype(np.int64)
        self.validation = np.asarray(self.validation, dtype=bool)
        self.qmc = np.asarray(self.qmc, dtype=bool)

    @property
    def collocation(self) -> np.ndarray:
        """(n,) bool: collocation samples."""
        return self.collocation_index >= 0

    @property
    def input_names(self) -> list[str]:
        return [s["name"] for s in self.inputs]


def _criterion(c: dict, use_validation: bool) -> float:
    v = c["validation_error"] if use_validation else c["loo_error"]
    return v if v is not None and np.isfinite(v) else math.inf


def select_surrogates(data: StudyData, sparse: str = "none") -> dict[str, dict]:
    """Fit all candidates of the design and choose one surrogate per QoI.

    Parameters
    ----------
    data
        The study's samples.
    sparse
        ``"none"`` (least squares only), ``"omp"`` or ``"lars"``: also fit every
        pair by that sparse method (also pairs with fewer samples than terms).

    Returns
    -------
    mapping QoI name -> ``{"surrogate": Surrogate, "candidates": [dict, ...]}``;
    each candidate has ``order``, ``oversampling``, ``n_terms`` (M),
    ``n_samples`` (usable), ``n_masked`` (failed or not done in range),
    ``method``, ``terms`` (kept terms), ``loo_error``, ``validation_error``,
    ``chosen`` and, when not fitted, ``note``.
    """
    d = len(data.inputs)
    usable = data.usable
    coll = data.collocation
    val = data.validation & usable
    use_validation = int(val.sum()) >= 2
    q = data.y.shape[1]
    methods = ["ols"] + ([sparse] if sparse not in (None, "none") else [])
    rec = recurrence_coefficients(data.inputs, max(data.orders))
    per_qoi: list[list[dict]] = [[] for _ in range(q)]
    fits: list[list[Surrogate | None]] = [[] for _ in range(q)]
    for order in sorted(set(int(o) for o in data.orders)):
        m = n_terms(order, d)
        alphas = multi_indices(order, d)
        psi_all = basis_matrix(data.x[coll & usable], alphas, rec)
        idx_all = data.collocation_index[coll & usable]
        psi_val = basis_matrix(data.x[val], alphas, rec)
        y_all = data.y[coll & usable]
        y_val = data.y[val]
        for ratio in sorted(set(float(r) for r in data.oversampling)):
            limit = collocation_count(order, d, ratio)
            rows = idx_all < limit
            n_use = int(rows.sum())
            n_range = int((coll & (data.collocation_index < limit)).sum())
            for method in methods:
                base = {"order": order, "oversampling": ratio, "n_terms": m, "n_samples": n_use,
                        "n_masked": n_range - n_use, "method": method, "terms": None,
                        "loo_error": None, "validation_error": None, "chosen": False}
                need = m if method == "ols" else 3
                if n_use < need:
                    note = (f"skipped: {n_use} usable samples < {need} "
                            f"{'terms' if method == 'ols' else 'needed'}")
                    for k in range(q):
                        per_qoi[k].append(dict(base, note=note))
                        fits[k].append(None)
                    continue
                psi, y = psi_all[rows], y_all[rows]
                if method == "ols":
                    coef, loo = fit_ols(psi, y)
                    verr = relative_error(y_val, psi_val @ coef) if use_validation else np.full(q, np.nan)
                    for k in range(q):
                        s = Surrogate(alphas, coef[:, k], data.inputs, order, n_use,
                                      {"loo_error": float(loo[k]),
                                       "validation_error": float(verr[k])}, "ols")
                        s._rec = rec
                        per_qoi[k].append(dict(base, terms=m, loo_error=float(loo[k]),
                                               validation_error=float(verr[k])))
                        fits[k].append(s)
                    continue
                for k in range(q):
                    sel, coef, loo, corrected = fit_sparse(psi, y[:, k], method)
                    verr = (float(relative_error(y_val[:, k], psi_val[:, sel] @ coef))
                            if use_validation else float("nan"))
                    s = Surrogate(alphas[sel], coef, data.inputs, order, n_use,
                                  {"loo_error": loo, "validation_error": verr,
                                   "loo_corrected": corrected}, method)
                    s._rec = rec
                    per_qoi[k].append(dict(base, terms=int(sel.size), loo_error=loo,
                                           validation_error=verr, loo_corrected=corrected))
                    fits[k].append(s)
    out = {}
    for k, name in enumerate(data.qois):
        cands, surr = per_qoi[k], fits[k]
        fitted = [i for i, s in enumerate(surr) if s is not None]
        if not fitted:
            raise AnalysisError(
                f"study {data.name!r}: QoI {name!r} has {int((coll & usable).sum())} usable "
                f"collocation samples, too few for every candidate (orders {list(data.orders)}, "
                f"oversampling {list(data.oversampling)}); run more samples or fix the failures")
        crit = [_criterion(cands[i], use_validation) for i in fitted]
        if np.isfinite(min(crit)):
            best = fitted[int(np.argmin(crit))]
        else:
            best = max(fitted, key=lambda i: (cands[i]["n_samples"], cands[i]["order"]))
            log.warning("study %s, QoI %s: no candidate has a finite %s error; chose the one "
                        "with the most samples", data.name, name,
                        "validation" if use_validation else "LOO")
        cands[best]["chosen"] = True
        out[name] = {"surrogate": surr[best], "candidates": cands,
                     "criterion": "validation_error" if use_validation else "loo_error"}
    return out
