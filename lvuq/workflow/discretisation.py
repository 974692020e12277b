"""The discretisation section of docs/findings.md: meshes and elements on shared Model A points.

Every mesh / element is compared with lv-medium P1 (the paper's default) on the
collocation points the studies share, beside the surrogate's error.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from lvuq.workflow.measurements import QOIS, Measurements, shared_points

__all__: list[str] = []  # the section is built by lvuq.workflow.findings

log = logging.getLogger(__name__)


def _discretisation(m: Measurements) -> list[str]:
    ref_name = m.name("disc-p1", mesh="lv-medium")
    cases = {"lv-coarse P1 (2 layers)": m.name("disc-p1", mesh="lv-coarse"),
             "lv-coarse-l4 P1 (4 layers)": m.name("disc-ref", mesh="lv-coarse-l4"),
             "lv-medium-l4 P1 (4 layers)": m.name("disc-ref", mesh="lv-medium-l4"),
             "lv-fine P1 (20,000 vertices, 3 layers)": m.name("disc-ref", mesh="lv-fine"),
             "lv-coarse P2": m.name("disc-p2", mesh="lv-coarse"),
             "lv-medium P2": m.name("disc-p2", mesh="lv-medium")}
    out = ["Relative differences to lv-medium P1 (the paper's mesh and element) on the Model A "
           "collocation points both studies hold (mean over the points of (y - y_medium) / y_medium, and of the "
           "sample std over those points):", "",
           "| discretisation | points | " + " | ".join(f"{q}: mean | std" for q in QOIS) + " |",
           "|---|---|" + "---|---|" * len(QOIS)]
    ref_an = m.analyses.get(ref_name) if ref_name else None
    worst = {q: [0.0, 0.0] for q in QOIS}
    for label, name in cases.items():
        if ref_an is None or name is None or name not in m.analyses:
            out.append(f"| {label} | not measured |" + " |" * (2 * len(QOIS)))
            continue
        ya, yr = shared_points(m.store, name, ref_name)
        cells = []
        for k, q in enumerate(QOIS):
            dm = float(np.mean((ya[:, k] - yr[:, k]) / yr[:, k]))
            ds = float(np.std(ya[:, k], ddof=1) / np.std(yr[:, k], ddof=1) - 1) if len(ya) > 2 else float("nan")
            if "coarse P1" not in label:  # the refined ones estimate the error of lv-medium P1
                worst[q] = [max(worst[q][0], abs(dm)), max(worst[q][1], abs(ds) if math.isfinite(ds) else 0.0)]
            cells.append(f"{dm:+.2%} | {ds:+.2%}")
        out.append(f"| {label} | {len(ya)} | " + " | ".join(cells) + " |")
    if ref_an is None:
        return out + ["", "lv-medium P1 (workflows/discretisation/p1.toml) is not measured yet."]
    out += ["", "The surrogate's own error on lv-medium P1 (order "
            f"{ref_an['cavity_volume']['order']}, {ref_an['cavity_volume']['n_samples']} samples): RMS error "
            "e = sqrt(validation error) x std bounds its error in the mean and in the std; relative to the mean and to "
            "the std below, beside the largest difference to a refined discretisation (4 layers, lv-fine, P2):", "",
            "| QoI | surrogate RMS error / mean | discretisation, mean | surrogate RMS error / std | discretisation, std "
            "| mean: discretisation below surrogate? | std: below? |", "|---|---|---|---|---|---|---|"]
    below = {"mean": [], "std": []}
    for q in QOIS:
        e = ref_an[q]
        rms = math.sqrt(max(e.get("validation_error") or e.get("loo_error") or 0.0, 0.0)) * e["std"]
        em, es = rms / abs(e["mean"]), rms / e["std"]
        below["mean"].append(worst[q][0] <= em)
        below["std"].append(worst[q][1] <= es)
        out.append(f"| {q} | {em:.2%} | {worst[q][0]:.2%} | {es:.1%} | {worst[q][1]:.1%} | "
                   f"{'yes' if worst[q][0] <= em else 'no'} | {'yes' if worst[q][1] <= es else 'no'} |")
    refined = [lab for lab, name in cases.items() if "coarse P1" not in lab and name in m.analyses]
    out += ["", f"Verdict on the paper's default, lv-medium P1 (refined references measured: {', '.join(refined) or 'none'}): "
            f"its discretisation error is below the surrogate's error in the mean for "
            f"{sum(below['mean'])} of 4 QoIs and in the std for {sum(below['std'])} of 4 "
            f"({', '.join(q for q, ok in zip(QOIS, below['std']) if ok) or 'none'}). "
            + ("So the default is justified for the means and stds." if all(below["mean"] + below["std"]) else
               "So the default is not justified by this criterion for every statistic: the means carry a "
               f"discretisation error of up to {max(w[0] for w in worst.values()):.1%} (largest in the "
               f"{max(worst, key=lambda q: worst[q][0])}), well below the differences to the original study "
               "discussed above, but above the surrogate's error; a paper-grade number needs a refined mesh.")]
    idx = []
    coarse = m.analyses.get(cases["lv-coarse P1 (2 layers)"] or "")
    if coarse is not None:  # the same order-2 design on both meshes
        idx += [(abs(v - ref_an[q]["sobol_main"][i]), "lv-coarse P1 (2 layers), order 2", q, i)
                for q in QOIS for i, v in coarse[q]["sobol_main"].items()]
    ref1: dict | None = None
    for label, name in cases.items():
        an = m.analyses.get(name) if name else None
        if an is None or "coarse P1" in label:
            continue
        n = an[QOIS[0]]["n_samples"]
        ref1 = ref1 or _order1_main(m.store, ref_name, n)  # lv-medium P1 with the same order-1 fit on the same points
        idx += [(abs(v - ref1[q][i]), f"{label}, order 1 on {n} points", q, i)
                for q in QOIS for i, v in an[q]["sobol_main"].items()]
    if idx:
        d, label, q, i = max(idx)
        sur = max(math.sqrt(max(ref_an[q].get("validation_error") or 0.0, 0.0)) for q in QOIS)
        out += ["", f"Largest change of a main Sobol index against lv-medium P1 (same surrogate on the same points): "
                f"{d:.3f} ({i}, {q}, {label}); the surrogate's own index error is of the order of sqrt(validation "
                f"error), up to {sur:.3f} on lv-medium P1: {'below' if d <= sur else 'above'} it."]
    return out


def _order1_main(store: Path, name: str, n: int) -> dict[str, dict]:
    """Main indices of an order-1 least-squares PCE on the first ``n`` collocation points of a study."""
    import dataclasses

    from lvuq.uq.analysis import analyze_data
    from lvuq.workflow.analysis import load_study_data

    data, _, _ = load_study_data(store, name)
    sub = data.prefix(n)
    none = np.zeros(len(sub.usable), dtype=bool)
    d = len(sub.input_names)
    sub = dataclasses.replace(sub, validation=none, qmc=none, orders=[1], oversampling=[n / (d + 1)],
                              candidate_rule=None)
    an, _ = analyze_data(sub, n_surrogate_samples=2000)
    return {q: an[q]["sobol_main"] for q in QOIS}
