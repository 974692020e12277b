"""The analysis of a study's samples: surrogates, statistics, Sobol indices, QMC check.

:func:`analyze_data` turns a :class:`~lvuq.uq.selection.StudyData` into the
per-QoI entries of the ``lvuq analyze`` document : the chosen
``order``, ``n_samples``, ``method``, ``terms``, ``validation_error``,
``loo_error``, ``mean``, ``std``, ``cov``, ``pi95``, ``skewness``,
``kurtosis`` (excess), the QMC check (``qmc_std`` with its 95% confidence
interval, ``qmc_rel_diff``), ``sobol_main``, ``sobol_total`` and every
model-selection ``candidates`` entry, ``surrogate`` (the kind chosen, "pce"
or "gp") and ``surrogates`` (per kind fitted, the best candidate's errors),
plus ``inert_inputs`` under
``_inputs``: the inputs whose total index is below :data:`INERT_THRESHOLD`
for every QoI ("could be fixed"). Numbers that are undefined (NaN) are
``null``. Of a PCE the statistics and indices are exact (coefficients,
quadrature); of a Gaussian-process emulator they are those of its posterior
mean from samples, the indices by Monte Carlo (:func:`lvuq.uq.mcsobol.mc_sobol`)
with ``sobol_main_ci95`` / ``sobol_total_ci95`` (estimator and emulator). Pure maths: reading the store and writing surrogates is the
orchestration layer's job (:mod:`lvuq.workflow.analysis`).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from lvuq.jsonsafe import to_json
from lvuq.uq.correction import add_surrogates, combined_errors, discrepancy
from lvuq.uq.mcsobol import mc_sobol
from lvuq.uq.pce import Surrogate
from lvuq.uq.qmc import qmc_check
from lvuq.uq.selection import StudyData, criterion, select_surrogates
from lvuq.uq.sobol import sobol_mapping
from lvuq.uq.statistics import sampled_statistics, surrogate_statistics

__all__ = ["INERT_THRESHOLD", "analyze_data", "describe_surrogate", "inert_inputs"]

log = logging.getLogger(__name__)

#: Inputs whose total Sobol index is below this for every QoI are flagged "could be fixed".
INERT_THRESHOLD = 0.01


def inert_inputs(entries: dict, threshold: float = INERT_THRESHOLD) -> list[str]:
    """Inputs whose total index is below ``threshold`` for every QoI of ``entries``.

    >>> inert_inputs({"y": {"sobol_total": {"a": 0.5, "b": 0.001}},
    ...               "z": {"sobol_total": {"a": 0.0, "b": 0.009}}})
    ['b']
    """
    qois = [q for q in entries if not q.startswith("_")]
    if not qois:
        return []
    names = list(entries[qois[0]]["sobol_total"])
    return [i for i in names
            if all((entries[q]["sobol_total"].get(i) or 0.0) < threshold for q in qois)]


def _entry(sel: dict, s: Surrogate, stats: dict, qmc: dict, main: dict, total: dict) -> dict:
    chosen = next(c for c in sel["candidates"] if c["chosen"])
    entry = {
        "order": s.order,
        "oversampling": chosen["oversampling"],
        "n_samples": s.n_samples,
        "n_masked": chosen["n_masked"],
        "method": s.method,
        "terms": int(s.terms),
        "surrogate": s.kind,
        "surrogates": _kinds(sel),
        "selected_by": sel["criterion"],
        "validation_error": s.errors.get("validation_error"),
        "loo_error": s.errors.get("loo_error"),
    }
    entry.update({key: stats[key] for key in ("mean", "std", "cov", "pi95", "skewness",
                                               "kurtosis", "moments_method")})
    entry.update(qmc)
    entry["sobol_main"] = main
    entry["sobol_total"] = total
    entry.update({k: stats[k] for k in ("sobol_method", "sobol_main_ci95", "sobol_total_ci95") if k in stats})
    entry["candidates"] = sel["candidates"]
    entry["density"] = stats["density"]
    return entry


def _kinds(sel: dict) -> dict:
    """Per kind of surrogate fitted, the errors of its best candidate (by the selection criterion)."""
    use_val = sel["criterion"] == "validation_error"
    out = {}
    for c in sel["candidates"]:
        kind = "gp" if c["method"] == "gp" else "pce"
        if c.get("validation_error") is None and c.get("loo_error") is None:
            continue
        best = out.get(kind)
        if best is None or criterion(c, use_val) < criterion(best, use_val):
            out[kind] = c
    return {k: {"method": c["method"], "order": c["order"], "validation_error": c.get("validation_error"),
                "loo_error": c.get("loo_error"), "chosen": bool(c.get("chosen"))} for k, c in out.items()}


def describe_surrogate(s, names, n_samples: int, rng) -> tuple[dict, dict, dict]:
    """Statistics, main and total Sobol indices (name -> value) of a chosen surrogate.

    A PCE: :func:`lvuq.uq.statistics.surrogate_statistics` and the coefficient formulas; a
    Gaussian-process emulator: :func:`lvuq.uq.statistics.sampled_statistics` of its posterior
    mean and :func:`lvuq.uq.mcsobol.mc_sobol` on it and on its posterior samples (the statistics
    then also hold ``sobol_method`` "monte-carlo", ``sobol_main_ci95`` and ``sobol_total_ci95``).
    """
    if s.kind == "pce":
        stats = surrogate_statistics(s, n_samples, rng=rng)
        main, total = sobol_mapping(names, s.multi_indices, s.coefficients)
        return stats, main, total
    stats = sampled_statistics(s, n_samples, rng=rng)
    mc = mc_sobol(s.evaluate, s.inputs, rng=rng, sample=s.sample)
    stats.update(sobol_method="monte-carlo", sobol_main_ci95=dict(zip(names, mc["main_ci95"].tolist())),
                 sobol_total_ci95=dict(zip(names, mc["total_ci95"].tolist())))
    return (stats, {n: float(v) for n, v in zip(names, mc["main"])},
            {n: float(v) for n, v in zip(names, mc["total"])})


def analyze_data(data: StudyData, sparse: str = "none", rng=0,
                 n_surrogate_samples: int = 100_000, low: tuple | None = None,
                 part: tuple[int, int] | None = None) -> tuple[dict, dict]:
    """The analysis entries (one per QoI, plus ``_inputs``) and the chosen surrogates (PCE or GP).

    Parameters
    ----------
    data
        The study's samples.
    sparse
        ``"none"``, ``"omp"`` or ``"lars"`` (:func:`lvuq.uq.selection.select_surrogates`).
    rng
        Seed or numpy Generator of the surrogate samples (PI95, density, and
        skewness/kurtosis when not by quadrature); one child stream per QoI.
    low
        ``(surrogates, y_lo, info)`` of a cheaper model on the same inputs
        (:mod:`lvuq.uq.correction`): QoI -> its surrogate, its values (n, q)
        at the samples' inputs, and a dict reported under ``correction``. The
        surrogates are then ``S_lo + S_delta`` with ``S_delta`` chosen among
        the design's candidates for the discrepancy ``y - y_lo``; their
        validation error is against ``y`` itself; a Gaussian-process emulator is then not a
        candidate (the sum needs two PCEs).
    part
        ``(k, n)``: only the QoIs ``data.qois[k::n]`` (the surrogates are still chosen for all, and
        each QoI keeps its own random stream): the analysis split into ``n`` tasks, whose results
        :func:`lvuq.workflow.analysis.merge_parts` joins into the whole analysis, equal to it. The
        ``_inputs`` entry then names the inputs inert for these QoIs.
    """
    if low is not None and "gp" in data.surrogates:
        log.warning("study %s: a multi-fidelity correction sums two PCEs; the Gaussian-process emulator is "
                    "not fitted", data.name)
        data = dataclasses.replace(data, surrogates=("pce",))
    fit_data = data if low is None else discrepancy(data, low[1])
    selected = select_surrogates(fit_data, sparse)
    if isinstance(rng, np.random.Generator):
        gens = rng.spawn(len(data.qois))
    else:
        gens = [np.random.default_rng(s) for s in np.random.SeedSequence(rng).spawn(len(data.qois))]
    qmc_rows = data.qmc & data.usable
    out: dict = {}
    surrogates: dict = {}
    mine = set(data.qois[part[0]::part[1]]) if part is not None else set(data.qois)
    for k, name in enumerate(data.qois):
        if name not in mine:
            continue
        sel = selected[name]
        s: Surrogate = sel["surrogate"]
        if low is not None:  # the cheap model's surrogate plus the discrepancy's
            delta, s = s, add_surrogates(low[0][name], s)
            s.errors = combined_errors(data, fit_data, k, s, delta)
        stats, main, total = describe_surrogate(s, data.input_names, n_surrogate_samples, gens[k])
        out[name] = _entry(sel, s, stats, qmc_check(data.y[qmc_rows, k], stats["mean"], stats["std"]),
                           main, total)
        if low is not None:
            lo = low[0][name]
            out[name]["correction"] = dict(low[2], low_fidelity_order=lo.order, low_fidelity_samples=lo.n_samples,
                                           discrepancy_order=delta.order,
                                           discrepancy_terms=int(delta.coefficients.size),
                                           discrepancy_validation_error=delta.errors.get("validation_error"),
                                           discrepancy_std=float(np.sqrt(delta.variance)))
        surrogates[name] = s
    out["_inputs"] = {"inert_threshold": INERT_THRESHOLD, "inert_inputs": inert_inputs(out)}
    return to_json(out), surrogates
