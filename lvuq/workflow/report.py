"""Markdown tables and the report of a study (``lvuq report``).

:func:`format_tables` gives the statistics table
``Quantity | mean | std (QMC) | cov | PI95`` (std shown as "pce (qmc)") and the
Sobol table (rows: inputs; per QoI a column "main / total");
:func:`write_report` writes ``report.md`` with those, the model-selection
table and one figure per QoI (``<qoi>.png``), plus ``analysis.json``; for an
adaptive design also :func:`format_adaptive` and the error-history figure
(``error_history.png``).
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from typing import Callable, Sequence

from lvuq.workflow.analysis import analyze_study
from lvuq.models.base import split_column
from lvuq.workflow.plots import render_job

__all__ = ["correction_of", "format_adaptive", "format_emulators", "format_moments", "format_selection",
           "format_tables", "render_here", "write_report"]

log = logging.getLogger(__name__)


def _g(v, fmt: str = ".4g") -> str:
    return "-" if v is None else format(v, fmt)


def _qois(analysis: dict) -> list[str]:
    return [k for k in analysis if not k.startswith("_")]


def correction_of(analysis: dict) -> dict | None:
    """The ``correction`` entry of a multi-fidelity study's analysis (:mod:`lvuq.uq.correction`), else None."""
    return next((analysis[q]["correction"] for q in _qois(analysis) if "correction" in analysis[q]), None)


def format_tables(analysis: dict) -> str:
    """The statistics and Sobol tables of an analysis document (Markdown).

    >>> a = {"y": {"mean": 3.5, "std": 3.72, "qmc_std": 3.7, "cov": 1.06, "pi95": [-4.0, 11.0],
    ...            "sobol_main": {"x1": 0.31}, "sobol_total": {"x1": 0.56}}}
    >>> print(format_tables(a).splitlines()[2])
    | y | 3.5 | 3.72 (3.7) | 1.06 | [-4, 11] |
    """
    qois = _qois(analysis)
    lines = ["| Quantity | mean | std (QMC) | cov | PI95 |", "|---|---|---|---|---|"]
    for q in qois:
        e = analysis[q]
        lo, hi = (e.get("pi95") or [None, None])[:2]
        lines.append(f"| {q} | {_g(e.get('mean'))} | {_g(e.get('std'))} ({_g(e.get('qmc_std'))}) "
                     f"| {_g(e.get('cov'), '.3g')} | [{_g(lo)}, {_g(hi)}] |")
    inputs: list[str] = []
    for q in qois:
        inputs += [i for i in analysis[q].get("sobol_main", {}) if i not in inputs]
    lines += ["", "Sobol indices, main / total:", "",
              "| Input | " + " | ".join(qois) + " |", "|---|" + "---|" * len(qois)]
    for i in inputs:
        cells = [f"{_g(analysis[q]['sobol_main'].get(i), '.3f')} / "
                 f"{_g(analysis[q]['sobol_total'].get(i), '.3f')}" for q in qois]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_moments(analysis: dict) -> str:
    """Skewness, excess kurtosis and the QMC comparison per QoI (Markdown)."""
    lines = ["| Quantity | skewness | kurtosis (excess) | QMC samples | QMC std [95% CI] "
             "| std rel. diff (pce - qmc) / qmc | PCE std in CI |", "|---|---|---|---|---|---|---|"]
    for q in _qois(analysis):
        e = analysis[q]
        diff = e.get("qmc_rel_diff")
        lo, hi = (e.get("qmc_std_ci95") or [None, None])[:2]
        inside = {True: "yes", False: "no"}.get(e.get("pce_std_in_ci"), "-")
        lines.append(f"| {q} | {_g(e.get('skewness'), '.3f')} | {_g(e.get('kurtosis'), '.3f')} | "
                     f"{e.get('n_qmc', 0)} | {_g(e.get('qmc_std'))} [{_g(lo)}, {_g(hi)}] | "
                     f"{'-' if diff is None else format(diff, '+.2%')} | {inside} |")
    inert = (analysis.get("_inputs") or {}).get("inert_inputs")
    if inert:
        thr = analysis["_inputs"].get("inert_threshold", 0.01)
        lines += ["", f"Could be fixed (total Sobol index < {thr:g} for every QoI): {', '.join(inert)}."]
    return "\n".join(lines)


def format_selection(analysis: dict) -> str:
    """The model-selection table: every candidate of every QoI, the chosen one in bold."""
    lines = ["| Quantity | order | ratio | terms | samples (masked) | method | validation error "
             "| LOO error | note |", "|---|---|---|---|---|---|---|---|---|"]
    for q in _qois(analysis):
        for c in analysis[q].get("candidates", []):
            b = "**" if c.get("chosen") else ""
            lines.append(
                f"| {b}{q}{b} | {'-' if c['order'] is None else c['order']} | {_g(c['oversampling'], 'g')} | "
                f"{c.get('terms') if c.get('terms') is not None else '-'} / {c['n_terms']} | "
                f"{c['n_samples']} ({c['n_masked']}) | {c['method']} | "
                f"{_g(c.get('validation_error'), '.3e')} | {_g(c.get('loo_error'), '.3e')} | "
                f"{'chosen' if c.get('chosen') else c.get('note', '')} |")
    return "\n".join(lines)


def format_emulators(analysis: dict) -> str:
    """PCE against Gaussian-process emulator per QoI (their best candidates' errors, the chosen kind), and the
    95% intervals of the indices of the QoIs whose emulator was chosen; "" when no emulator was fitted.

    >>> a = {"y": {"surrogate": "gp", "surrogates": {"pce": {"validation_error": 2e-3, "loo_error": 3e-3},
    ...      "gp": {"validation_error": 1e-3, "loo_error": 1e-3}}, "sobol_main_ci95": {"x1": [0.3, 0.33]},
    ...      "sobol_total_ci95": {"x1": [0.55, 0.57]}}}
    >>> print(format_emulators(a).splitlines()[2])
    | y | 2.000e-03 (3.000e-03) | 1.000e-03 (1.000e-03) | gp |
    """
    qois = [q for q in _qois(analysis) if "gp" in (analysis[q].get("surrogates") or {})]
    if not qois:
        return ""
    lines = ["| Quantity | PCE validation (LOO) | GP validation (LOO) | chosen |", "|---|---|---|---|"]
    for q in qois:
        k = analysis[q]["surrogates"]
        cell = {n: (f"{_g((k.get(n) or {}).get('validation_error'), '.3e')} "
                    f"({_g((k.get(n) or {}).get('loo_error'), '.3e')})") for n in ("pce", "gp")}
        lines.append(f"| {q} | {cell['pce']} | {cell['gp']} | {analysis[q].get('surrogate')} |")
    gp = [q for q in qois if analysis[q].get("sobol_main_ci95")]
    if gp:
        lines += ["", "Sobol indices of the emulators (Monte Carlo; 95% intervals of estimator and emulator), "
                  "main / total:", "", "| Quantity | Input | main [95%] | total [95%] |", "|---|---|---|---|"]
        for q in gp:
            e = analysis[q]
            for i, (lo, hi) in e["sobol_main_ci95"].items():
                tlo, thi = e["sobol_total_ci95"][i]
                lines.append(f"| {q} | {i} | {_g(e.get('sobol_main', {}).get(i), '.3f')} [{lo:.3f}, {hi:.3f}] | "
                             f"{_g(e.get('sobol_total', {}).get(i), '.3f')} [{tlo:.3f}, {thi:.3f}] |")
    return "\n".join(lines)


def format_adaptive(analysis: dict) -> str:
    """The outcome of an adaptive design: status, and per QoI the last refit's error and surrogate.

    >>> a = {"_adaptive": {"status": "converged", "target_error": 1e-3, "max_samples": 300,
    ...      "n_runs": 120, "missed": {}, "history": [{"n_collocation": 70, "n_runs": 120,
    ...      "qois": {"y": {"error": 4e-4, "criterion": "validation_error", "order": 6,
    ...      "method": "lars", "terms": 20, "n_samples": 70}}}]}}
    >>> print(format_adaptive(a).splitlines()[-1])
    | y | 4.000e-04 | yes | 6 | lars | 20 | 70 |
    """
    ad = analysis.get("_adaptive") or {}
    hist = ad.get("history") or []
    if not hist:
        return ""
    target = ad.get("target_error")
    status = ad.get("status")
    head = {"converged": f"Target error {target:g} met for every QoI with {ad.get('n_runs')} model runs "
                         f"(budget {ad.get('max_samples')}).",
            "budget": f"Budget of {ad.get('max_samples')} model runs spent at {ad.get('n_runs')} runs; "
                      f"target error {target:g} missed by "
                      + ", ".join(f"{q} ({_g(v.get('error'), '.3e')}, {_g(v.get('factor'), '.3g')} x target)"
                                  for q, v in (ad.get("missed") or {}).items()) + "."}.get(
        status, f"Adaptive design {status} at {ad.get('n_runs')} model runs (target {target:g}).")
    last = hist[-1]
    lines = [head, "", f"{len(hist)} refits; the last, on {last['n_collocation']} collocation samples:", "",
             "| Quantity | error | met | order | method | terms | samples |", "|---|---|---|---|---|---|---|"]
    for q, v in last["qois"].items():
        e = v.get("error")
        met = "-" if e is None else ("yes" if e <= target else "no")
        lines.append(f"| {q} | {_g(e, '.3e')} | {met} | {v.get('order', '-')} | {v.get('method', '-')} | "
                     f"{v.get('terms', '-')} | {v.get('n_samples', '-')} |")
    return "\n".join(lines)


def _qoi_axes(store_path: Path, study: str) -> dict:
    """The vector QoIs' abscissae stored with the study (none for a store without them)."""
    from lvuq.sweep.store import read_attrs

    try:
        return dict(read_attrs(store_path, study).get("qoi_axes") or {})
    except Exception:  # noqa: BLE001 - a figure without its abscissa is still a figure
        return {}


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "qoi"


def _shape_groups(analysis: dict) -> list[str]:
    """The material / fibers / shape table of a study with geometry inputs (else nothing)."""
    from lvuq.workflow.findings_shape import group_table

    rows = group_table(analysis)
    return ["Sums of the main (total) Sobol indices of the input groups (material: C, K, bff, bxx, bfx; fibers: the "
            "four angles; shape: the geometry inputs):", "", *rows, ""] if rows else []


def render_here(jobs: Sequence[tuple]) -> list[bytes]:
    """Draw figure jobs ``(plot name, args)`` in this process (:func:`lvuq.workflow.plots.render_job`)."""
    return [render_job(job) for job in jobs]


def write_report(store_path: str | Path, study: str, out_dir: str | Path | None = None,
                 analysis: dict | None = None, sparse: str = "none",
                 render: Callable[[Sequence[tuple]], list[bytes]] | None = None) -> Path:
    """Write ``report.md`` (tables, model selection, figures) for one study.

    Parameters
    ----------
    store_path, study
        The store and study.
    out_dir
        Output folder (default ``report-<study>`` next to the store).
    analysis
        A document from :func:`lvuq.workflow.analysis.analyze_study`; computed (and the
        surrogates written) when not given.
    sparse
        Passed to ``analyze_study`` when ``analysis`` is None.
    render
        Draws the figures: called once with the list of jobs ``(plot name, args)``
        (:func:`lvuq.workflow.plots.render_job`), returns their PNG bytes in order;
        default :func:`render_here` (``lvuq run`` draws them on the cluster's workers, in parallel).

    Returns
    -------
    The path of report.md.
    """
    store_path = Path(store_path)
    out = Path(out_dir) if out_dir else store_path.parent / f"report-{study}"
    out.mkdir(parents=True, exist_ok=True)
    if analysis is None:
        analysis = analyze_study(store_path, study, sparse=sparse)
    info = analysis.get("_study", {})
    counts = info.get("counts", {})
    parts = [f"# lvuq report: study `{study}`", "",
             f"Store: `{store_path}`; model: `{info.get('model')}`; "
             f"inputs: {', '.join(info.get('inputs', []))}.", ""]
    if counts:
        parts += ["| role | ok | failed | not done |", "|---|---|---|---|"]
        for role, c in counts.items():
            parts.append(f"| {role} | {c.get('ok', 0)} | {c.get('failed', 0)} | "
                         f"{c.get('pending', 0) + c.get('running', 0)} |")
        parts.append("")
    if info.get("failed"):
        parts.append(f"{info['failed']} failed samples were masked in the analysis. Reasons:")
        parts += [f"- {n} x `{r}`" for r, n in info.get("failure_reasons", {}).items()]
        parts.append("")
    parts += ["## Statistics and Sobol indices", "",
              "Mean and std from the PCE coefficients, std of the direct QMC samples in "
              "parentheses; cov = std / |mean|; PI95 from surrogate samples.", "",
              format_tables(analysis), "", *_shape_groups(analysis), format_moments(analysis), "", "## Model selection", "",
              "Chosen per QoI by the smallest validation error (LOO without validation "
              "samples); errors are mean squared errors relative to the sample variance.", "",
              format_selection(analysis), ""]
    emulators = format_emulators(analysis)
    if emulators:
        parts += ["## Emulators", "", "The analysis fitted a PCE and a Gaussian-process emulator per QoI and uses "
                  "the one with the smaller validation error (LOO without validation samples); the statistics of "
                  "an emulator are those of its posterior mean, from samples.", "", emulators, ""]
    corr = correction_of(analysis)
    if corr:  # a multi-fidelity study: the candidates above are fits of the discrepancy
        parts[-1:-1] = ["", f"Multi-fidelity study: the candidates are PCEs of the discrepancy to the surrogates of "
                        f"{corr['low_fidelity']!r} (its samples at {corr['from_samples']} of these points, its "
                        f"surrogate at {corr['from_surrogate']}), their errors relative to the discrepancy's "
                        "variance; the surrogate used is the sum, whose validation error against this study's "
                        "own samples is in the tables above."]
    figures: list[tuple[str, tuple]] = []  # (file name, job), drawn together at the end
    if analysis.get("_adaptive"):
        png = out / "error_history.png"
        figures.append((png.name, ("error_history", (analysis["_adaptive"],))))
        parts += ["## Adaptive design", "",
                  "Errors are the selection criterion of each QoI's chosen surrogate (validation error; "
                  "LOO, corrected for sparse fits, without validation samples) after each batch.", "",
                  format_adaptive(analysis), "", f"![error history]({png.name})", ""]
    parts += ["## Figures", ""]
    vectors: dict[str, list[str]] = {}
    for q in _qois(analysis):
        base, k = split_column(q)
        if k is not None:  # a component of a vector QoI: one figure for the whole vector
            vectors.setdefault(base, []).append(q)
            continue
        png = out / f"{_slug(q)}.png"
        figures.append((png.name, ("qoi", (q, analysis[q]))))
        parts += [f"### {q}", "", f"![{q}]({png.name})", ""]
    axes = _qoi_axes(store_path, study) if vectors else {}
    for base, cols in vectors.items():
        png = out / f"vector-{_slug(base)}.png"
        figures.append((png.name, ("vector", (base, [analysis[c] for c in cols], axes.get(base)))))
        parts += [f"### {base} (vector of {len(cols)})", "", f"![{base}]({png.name})", ""]
    for (name, _), data in zip(figures, (render or render_here)([job for _, job in figures])):
        (out / name).write_bytes(data)
    (out / "analysis.json").write_text(json.dumps(analysis, indent=1))
    path = out / "report.md"
    path.write_text("\n".join(parts))
    log.info("report written to %s", path)
    return path
