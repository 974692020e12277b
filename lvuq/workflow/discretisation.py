"""The discretisation section of docs/findings.md: meshes and elements on shared Model A points.

Every mesh / element is compared with lv-medium P1 (the paper's default) on the
collocation points the studies share. The discretisation error of a candidate
default (lv-medium P1, lv-medium P2) is its difference to the finest
discretisation measured, lv-medium-l4 P2 (the same surfaces, 4 cell layers,
quadratic elements), in the mean, the std and the main Sobol indices; it is set
beside the candidate's own surrogate error. The surfaces' own (geometric) error
is the difference of the unloaded QoIs of lv-medium and lv-fine, which no
element order removes.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import numpy as np

from lvuq.workflow.measurements import QOIS, Measurements, shared_points

__all__: list[str] = []  # the section is built by lvuq.workflow.findings

log = logging.getLogger(__name__)

#: (label, scan, mesh) of every discretisation measured; the last is the finest, the reference
CASES = (("lv-coarse P1 (2 layers)", "disc-p1", "lv-coarse"),
         ("lv-medium P1 (2 layers, the paper's default)", "disc-p1", "lv-medium"),
         ("lv-coarse-l4 P1 (4 layers)", "disc-ref", "lv-coarse-l4"),
         ("lv-medium-l4 P1 (4 layers)", "disc-ref", "lv-medium-l4"),
         ("lv-fine P1 (20,000 vertices, 3 layers)", "disc-ref", "lv-fine"),
         ("lv-coarse P2", "disc-p2", "lv-coarse"),
         ("lv-medium P2", "disc-p2", "lv-medium"),
         ("lv-medium-l4 P2 (4 layers)", "disc-p2ref", "lv-medium-l4"))
#: the multi-fidelity candidate: (label, scan, mesh) of lv-medium P1 corrected to the reference's discretisation
#: ([correction]: 25 P2 solves on lv-medium-l4), as workflows/paper/model-a-p2.toml does
CORRECTED = ("lv-medium P1 + correction to lv-medium-l4 P2 (order 1, 15 + 10 P2 solves)", "disc-p2corr",
             "lv-medium-l4")
#: the candidates for the paper's default, judged against the finest
CANDIDATES = ("lv-medium P1 (2 layers, the paper's default)", "lv-medium P2", CORRECTED[0])
#: the statistics judged
STATISTICS = ("mean", "std", "indices")


def _names(m: Measurements) -> dict[str, str | None]:
    return {label: m.name(scan, mesh=mesh) for label, scan, mesh in CASES}


def _candidate_names(m: Measurements) -> dict[str, str | None]:
    return dict(_names(m), **{CORRECTED[0]: m.name(CORRECTED[1], mesh=CORRECTED[2])})


def _discretisation(m: Measurements) -> list[str]:
    names = _names(m)
    paper = names[CASES[1][0]]
    out = _against(m, names, paper, "lv-medium P1 (the paper's mesh and element)")
    if paper not in m.analyses:
        return out + ["", "lv-medium P1 (workflows/discretisation/p1.toml) is not measured yet."]
    ref_label = CASES[-1][0]
    ref = names[ref_label]
    if ref not in m.analyses:
        return out + ["", f"The reference {ref_label} (workflows/discretisation/p2-refine.toml) is not measured yet."]
    out += ["", f"Discretisation error of the candidates for the paper's default: the difference to {ref_label}, the "
            "finest discretisation measured, on the points both hold - in the mean and the std over those points and "
            "in the main Sobol indices (the same surrogate fitted to both on the same points: order 2 on 83 points) - "
            "beside the candidate's own surrogate error (its order-2 PCE on 83 points: RMS error e = sqrt(validation "
            "error) x std, relative to the mean and to the std; for the indices sqrt(validation error), the order of "
            "its index error):", "",
            "| candidate | QoI | mean: discretisation | surrogate | std: discretisation | surrogate "
            "| largest main index change | surrogate | below the surrogate's error (mean / std / indices) |",
            "|---|---|---|---|---|---|---|---|---|"]
    verdicts = {}
    names = _candidate_names(m)
    for label in CANDIDATES:
        name = names[label]
        if name not in m.analyses:
            out.append(f"| {label} | not measured |" + " |" * 7)
            continue
        verdicts[label] = _judge(m, name, ref, label, out)
    out += ["", _geometry(m)]
    out += ["", _verdict(verdicts, ref_label)]
    return out


def _against(m: Measurements, names: dict, base: str | None, base_label: str) -> list[str]:
    """Table of mean and std differences of every discretisation to ``base`` on shared points."""
    out = [f"Relative differences to {base_label} on the Model A collocation points both studies hold (mean over "
           "the points of (y - y_medium) / y_medium, and of the sample std over those points):", "",
           "| discretisation | points | " + " | ".join(f"{q}: mean | std" for q in QOIS) + " |",
           "|---|---|" + "---|---|" * len(QOIS)]
    for label, name in names.items():
        if name == base:
            continue
        if base not in m.analyses or name is None or name not in m.analyses:
            out.append(f"| {label} | not measured |" + " |" * (2 * len(QOIS)))
            continue
        ya, yr = shared_points(m.store, name, base)
        cells = [f"{dm:+.2%} | {ds:+.2%}" for dm, ds in (_differences(ya[:, k], yr[:, k]) for k in range(len(QOIS)))]
        out.append(f"| {label} | {len(ya)} | " + " | ".join(cells) + " |")
    return out


def _differences(ya: np.ndarray, yr: np.ndarray) -> tuple[float, float]:
    """Mean pointwise relative difference and relative difference of the sample stds."""
    dm = float(np.mean((ya - yr) / yr))
    ds = float(np.std(ya, ddof=1) / np.std(yr, ddof=1) - 1) if len(ya) > 2 else float("nan")
    return dm, ds


def _judge(m: Measurements, name: str, ref: str, label: str, out: list[str]) -> list[dict]:
    """Rows of the candidate-vs-reference table; per QoI the discretisation and surrogate errors."""
    an, an_ref = m.analyses[name], m.analyses[ref]
    if "correction" in an[QOIS[0]]:
        return _judge_corrected(an, an_ref, label, out)
    ya, yr = shared_points(m.store, name, ref)
    n, n_ref = an[QOIS[0]]["n_samples"], an_ref[QOIS[0]]["n_samples"]
    if n == n_ref:  # the same design: the same order-2 surrogates on the same points
        main, main_ref = ({q: a[q]["sobol_main"] for q in QOIS} for a in (an, an_ref))
        how = f"order 2, {n}"
    else:
        k = min(n, n_ref, len(ya))
        main, main_ref, how = _order1_main(m.store, name, k), _order1_main(m.store, ref, k), f"order 1, {k}"
    rows = []
    for k, q in enumerate(QOIS):
        dm, ds = _differences(ya[:, k], yr[:, k])
        di, inp = max((abs(v - main_ref[q][i]), i) for i, v in main[q].items())
        r = _judged(q, an[q], dm, ds, di, inp)
        rows.append(r)
        out.append(_table_row(label, r, f"{how} points"))
    return rows


def _judged(q: str, e: dict, dm: float, ds: float, di: float, inp: str) -> dict:
    """One QoI's differences (mean, std, largest main index ``di`` of input ``inp``) beside the candidate's
    surrogate error ``e``: RMS error sqrt(validation error) x std for the mean, sqrt(validation error) else."""
    err = math.sqrt(max(e.get("validation_error") or e.get("loo_error") or 0.0, 0.0))
    r = {"qoi": q, "mean": (dm, err * e["std"] / abs(e["mean"])), "std": (ds, err), "indices": (di, err),
         "input": inp, "error": err}
    r["ok"] = {s: abs(r[s][0]) <= r[s][1] for s in STATISTICS}
    return r


def _table_row(label: str, r: dict, how: str) -> str:
    """The candidate-vs-reference table's row of one QoI (:func:`_judged`)."""
    return (f"| {label} | {r['qoi']} | {r['mean'][0]:+.2%} | {r['mean'][1]:.2%} | {r['std'][0]:+.1%} | "
            f"{r['error']:.1%} | {r['indices'][0]:.3f} ({r['input']}; {how}) | {r['error']:.3f} | "
            f"{' / '.join('yes' if r['ok'][s] else 'no' for s in STATISTICS)} |")


def _judge_corrected(an: dict, an_ref: dict, label: str, out: list[str]) -> list[dict]:
    """The multi-fidelity candidate: its surrogate's mean, std and main indices against the reference's
    (its own samples are too few to compare point by point); its surrogate error from its validation
    error against its own (P2) validation samples."""
    rows = []
    for q in QOIS:
        e, r_ = an[q], an_ref[q]
        di, inp = max((abs(v - r_["sobol_main"][i]), i) for i, v in e["sobol_main"].items())
        r = _judged(q, e, e["mean"] / r_["mean"] - 1.0, e["std"] / r_["std"] - 1.0, di, inp)
        rows.append(r)
        c = e["correction"]
        out.append(_table_row(label, r, f"P1 order {c['low_fidelity_order']} + order {c['discrepancy_order']} on "
                                        f"{e['n_samples']} P2 points"))
    return rows


def _geometry(m: Measurements) -> str:
    """The surfaces' own error: unloaded QoIs of lv-medium against lv-fine (as ``lvuq mesh info`` reports them)."""
    from lvuq.lv.geometry import mesh_info

    q = {}
    for mesh in ("lv-medium", "lv-fine"):
        path = _mesh_path(m, mesh)
        q[mesh] = None if path is None else mesh_info(path).get("qoi")
        if q[mesh] is None:
            return "The geometric error of the lv-medium surfaces (against lv-fine) is not measured."
    diffs = ", ".join(f"{k} {(q['lv-medium'][k] - q['lv-fine'][k]) / q['lv-fine'][k]:+.2%}"
                      for k in ("cavity_volume", "wall_volume"))
    return ("The element order does not change the surfaces: the unloaded lv-medium differs from the finer lv-fine "
            f"surfaces by {diffs} (wall thickness and apex position are exact on both), a geometric error that "
            "lv-medium P1 and lv-medium P2 share and that only finer surfaces remove.")


def _verdict(verdicts: dict[str, list[dict]], ref_label: str) -> str:
    parts = []
    for label, rows in verdicts.items():
        counts = ", ".join(f"{s} {sum(r['ok'][s] for r in rows)} of {len(rows)}" for s in STATISTICS)
        parts.append(f"{label}: below its surrogate's error for {counts} QoIs")
    text = f"Verdict against {ref_label}: " + "; ".join(parts) + "."
    paper, p2, corrected = (verdicts.get(c) for c in CANDIDATES)
    if paper is None or p2 is None:
        return text

    def passes(rows):
        return rows is not None and all(all(r["ok"].values()) for r in rows)

    def worst(rows):
        """The statistic that misses its surrogate's error by the largest factor."""
        return _stat_of(rows, worst_of(rows), "against a surrogate error of")

    def missed(s):
        return ", ".join(r["qoi"] for r in paper if not r["ok"][s]) or "none"

    if passes(paper):
        return text + (" The paper's default, lv-medium P1, is justified: its discretisation error is below its "
                       "surrogate's error in every statistic.")
    text += (f" lv-medium P1 alone, the paper's P1 default, is not justified by this criterion (its largest miss: "
             f"{worst(paper)}; main indices beyond the surrogate's error: {missed('indices')}; stds: "
             f"{missed('std')}).")
    if not passes(p2):
        return text + f" Nor is lv-medium P2 (its largest miss: {worst(p2)}); a finer reference is needed."
    text += (" lv-medium P2 is: its discretisation error is below its surrogate's error in the mean, the std and the "
             "main indices of every QoI - the step from 2 to 4 cell layers changes P2's Model A statistics by less "
             "than the surrogate's error (up to the geometric error of the surfaces, which all lv-medium candidates "
             "share) - but at about 10x the cost of a P1 solve it would take the 12-minute reproduction to 1-2 "
             "hours.")
    if passes(corrected):
        text += (f" {CORRECTED[0]} is on the reference's own discretisation, so this row measures the correction "
                 "alone: P1's surrogate plus an order-1 PCE of the difference fitted on 15 P2 solves (validated on "
                 "10 more) is within its surrogate's error of that discretisation's 83-point study in every "
                 "statistic; its discretisation error is that of lv-medium-l4 P2, the finer side of the step "
                 "above. This is the paper workflow's default for Model A: workflows/paper/model-a-p2.toml corrects "
                 "model-a (P1, 1,130 solves) with 25 lv-medium-l4 P2 solves in the same way, and its statistics "
                 "and Sobol indices are the Model A numbers to quote; model-a's own P1 numbers stay beside them in "
                 "the report and carry the P1 errors above.")
    elif corrected is not None:
        text += (f" {CORRECTED[0]} is not within its surrogate's error of that discretisation's own study (its "
                 f"largest miss: {worst(corrected)}); the paper workflow's Model A then carries the P1 errors above.")
    return text


def worst_of(rows: list[dict]) -> tuple[str, str]:
    """(QoI, statistic) of the largest miss (ratio of difference to tolerance) among ``rows``."""
    s, r = max(((s, r) for r in rows for s in STATISTICS if not r["ok"][s]),
               key=lambda sr: abs(sr[1][sr[0]][0]) / max(sr[1][sr[0]][1], 1e-300))
    return r["qoi"], s


def _stat_of(rows: list[dict], which: tuple[str, str], against: str = "against") -> str:
    """That statistic's difference and tolerance in ``rows``, as the verdict prints it (percentages with two
    significant digits at least: a 0.045% difference is not printed as 0.0%)."""
    q, s = which
    d, e = next(r for r in rows if r["qoi"] == q)[s]
    if s == "indices":
        return f"{q} {s} {d:.3f} {against} {e:.3f}"

    def pct(v, sign=""):
        digits = 1 if abs(v) >= 0.01 or v == 0 else 2 if abs(v) >= 0.001 else 3
        return format(v, f"{sign}.{digits}%")

    return f"{q} {s} {pct(d, '+')} {against} {pct(e)}"


def _mesh_path(m: Measurements, mesh: str) -> Path | None:
    for scan in m.scans.values():
        for p in scan.points:
            path = Path(p.study.options.get("mesh", ""))
            if path.stem == mesh and path.is_file():
                return path
    return None


def _order1_main(store: Path, name: str, n: int) -> dict[str, dict]:
    """Main indices of an order-1 least-squares PCE on the first ``n`` collocation points of a study."""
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
