"""The combined report of a scan: statistics and Sobol indices against the scanned values.

:func:`write_scan_report` writes ``report.md`` (next to the store by default,
``report-<scan name>``) with

- one table of mean, std (QMC std [95% CI]) and cov per QoI, a row per scan point;
- one Sobol table per QoI, a row per scan point, a column per input ("main / total");
- the inputs that could be fixed at every point (total index < 0.01 for every QoI);
- one figure per QoI (``scan-<qoi>.png``): mean +- std, and the main and total
  indices of every input, against the scanned value;

plus ``analyses.json`` (study -> analysis document) and ``scan.json`` (the
points and their values). With one numeric scanned key the x axis is that
value (one line per combination of the other keys); otherwise the points sit side by side, labelled by their values.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Mapping

import numpy as np

from lvuq.workflow.plots import save_png
from lvuq.workflow.scan import Scan, value_label

__all__ = ["plot_scan_qoi", "point_label", "scan_sobol_tables", "scan_stats_table", "write_scan_report"]

log = logging.getLogger(__name__)


def _g(v, fmt: str = ".4g") -> str:
    return "-" if v is None else format(v, fmt)


def point_label(scan: Scan, values: Mapping) -> str:
    """``pressure = 0.5, follower = false`` for one point."""
    return ", ".join(f"{scan.short(k)} = {value_label(v) if isinstance(v, (str, bool)) else format(v, 'g')}"
                     for k, v in values.items())


def _qois(analysis: Mapping) -> list[str]:
    return [q for q in analysis if not q.startswith("_")]


def scan_stats_table(scan: Scan, analyses: Mapping[str, dict]) -> str:
    """Markdown: a row per point, per QoI mean | std (QMC std [95% CI]) | cov."""
    pts = [p for p in scan.points if p.study.name in analyses]
    if not pts:
        return "(no study of this scan is analysed yet)"
    qois = _qois(analyses[pts[0].study.name])
    keys = [scan.short(k) for k in scan.keys]
    lines = ["| " + " | ".join(keys) + " | " + " | ".join(f"{q}: mean | std (QMC [95% CI]) | cov" for q in qois) + " |",
             "|" + "---|" * len(keys) + "---|---|---|" * len(qois)]
    for p in pts:
        an = analyses[p.study.name]
        cells = []
        for q in qois:
            e = an[q]
            lo, hi = (e.get("qmc_std_ci95") or [None, None])[:2]
            cells.append(f"{_g(e.get('mean'))} | {_g(e.get('std'), '.3g')} ({_g(e.get('qmc_std'), '.3g')} "
                         f"[{_g(lo, '.3g')}, {_g(hi, '.3g')}]) | {_g(e.get('cov'), '.3g')}")
        lines.append("| " + " | ".join(value_label(v) for v in p.values.values()) + " | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def scan_sobol_tables(scan: Scan, analyses: Mapping[str, dict]) -> str:
    """Markdown: per QoI a table, a row per point, a column per input (main / total)."""
    pts = [p for p in scan.points if p.study.name in analyses]
    if not pts:
        return ""
    keys = [scan.short(k) for k in scan.keys]
    out = []
    for q in _qois(analyses[pts[0].study.name]):
        inputs = list(analyses[pts[0].study.name][q].get("sobol_main", {}))
        out += [f"#### {q}: Sobol indices, main / total", "",
                "| " + " | ".join(keys) + " | " + " | ".join(inputs) + " |",
                "|" + "---|" * (len(keys) + len(inputs))]
        for p in pts:
            e = analyses[p.study.name][q]
            cells = [f"{_g(e['sobol_main'].get(i), '.3f')} / {_g(e['sobol_total'].get(i), '.3f')}" for i in inputs]
            out.append("| " + " | ".join(value_label(v) for v in p.values.values()) + " | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def _groups(scan: Scan, pts) -> tuple[list[tuple[str, list]], list[str] | None, str]:
    """Lines to draw: (label, points) per combination of the keys after the first, x from the first key.

    With a numeric first key the x axis is its value (tick labels None); otherwise the points of a
    group sit side by side, labelled by their first-key value.
    """
    first, rest = scan.keys[0], scan.keys[1:]
    groups: dict[str, list] = {}
    for p in pts:
        label = ", ".join(f"{scan.short(k)} = {value_label(p.values[k])}" for k in rest)
        groups.setdefault(label, []).append(p)
    numeric = all(isinstance(p.values[first], (int, float)) and not isinstance(p.values[first], bool) for p in pts)
    ticks = None if numeric else list(dict.fromkeys(value_label(p.values[first]) for p in pts))
    return list(groups.items()), ticks, scan.short(first)


def plot_scan_qoi(scan: Scan, analyses: Mapping[str, dict], qoi: str, path: Path) -> Path:
    """mean +- std, main and total indices of one QoI against the scanned value (PNG).

    One line per combination of the other scanned keys (solid, dashed, ...); in the index panels one
    colour per input, inputs with a total index < 0.01 at every point left out.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pts = [p for p in scan.points if p.study.name in analyses]
    groups, ticks, xlabel = _groups(scan, pts)
    first = scan.keys[0]

    def xs(group):
        if ticks is None:
            return np.array([float(p.values[first]) for p in group])
        return np.array([ticks.index(value_label(p.values[first])) for p in group], dtype=float)

    fig = Figure(figsize=(15, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax, mx, tx = fig.subplots(1, 3)
    nan = float("nan")
    styles = ["-", "--", ":", "-."]
    entries_all = [analyses[p.study.name][qoi] for p in pts]
    inputs = list(entries_all[0].get("sobol_main", {})) if entries_all else []
    shown = [i for i in inputs if max((e["sobol_total"].get(i) or 0.0) for e in entries_all) >= 0.01]
    for g, (label, group) in enumerate(groups):
        x = xs(group)
        entries = [analyses[p.study.name][qoi] for p in group]
        ls = styles[g % len(styles)]
        mean = np.array([nan if e.get("mean") is None else e["mean"] for e in entries])
        std = np.array([nan if e.get("std") is None else e["std"] for e in entries])
        ax.errorbar(x, mean, yerr=std, fmt="o", ls=ls, color=f"C{g}", capsize=4,
                    label=f"PCE mean $\\pm$ std{', ' + label if label else ''}")
        qmc = np.array([nan if e.get("qmc_mean") is None else e["qmc_mean"] for e in entries])
        ax.plot(x, qmc, "x", color=f"C{g}")
        for k, name in enumerate(inputs):
            if name not in shown:
                continue
            main = [e["sobol_main"].get(name) for e in entries]
            total = [e["sobol_total"].get(name) for e in entries]
            mx.plot(x, [nan if v is None else v for v in main], marker="o", ls=ls, color=f"C{k % 10}",
                    label=name if g == 0 else None)
            tx.plot(x, [nan if v is None else v for v in total], marker="o", ls=ls, color=f"C{k % 10}",
                    label=name if g == 0 else None)
    ax.set_ylabel(qoi)
    ax.set_title(f"{qoi}: mean $\\pm$ std (x: QMC mean)", fontsize=9)
    ax.legend(fontsize=7)
    for a, title in ((mx, "main index $S_i$"), (tx, "total index $S_i^T$")):
        a.set_ylim(-0.02, 1.02)
        lines = ", ".join(f"{lab} {'solid dashed dotted dash-dot'.split()[g % 4]}" for g, (lab, _) in enumerate(groups))
        a.set_title(f"{qoi}: {title}" + (f" ({lines})" if len(groups) > 1 else ""), fontsize=8)
        a.legend(fontsize=7, ncol=2)
    for a in (ax, mx, tx):
        a.set_xlabel(xlabel)
        if ticks is not None:
            a.set_xticks(np.arange(len(ticks)), ticks, rotation=20, ha="right", fontsize=7)
    return save_png(fig, path, 100)


def write_scan_report(store_path: str | Path, scan: Scan, analyses: Mapping[str, dict], out_dir: str | Path) -> Path:
    """Write ``report.md`` of a scan; ``analyses``: study name -> analysis document."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pts = [p for p in scan.points if p.study.name in analyses]
    parts = [f"# lvuq scan `{scan.name}`", "",
             f"Scan file: `{scan.path}`; store: `{store_path}`; scanned: "
             + "; ".join(f"`{k}` = {list(dict.fromkeys(value_label(p.values[k]) for p in scan.points))}"
                         for k in scan.keys) + ".", "",
             "| study | " + " | ".join(scan.short(k) for k in scan.keys) + " |", "|---|" + "---|" * len(scan.keys)]
    parts += [f"| {p.study.name} | " + " | ".join(value_label(v) for v in p.values.values()) + " |" for p in pts]
    parts += ["", "## Statistics against the scanned values", "",
              "Mean, std and cov from the PCE; the QMC std of the direct samples with its 95% confidence "
              "interval in parentheses.", "", scan_stats_table(scan, analyses), "",
              "## Sobol indices against the scanned values", "", scan_sobol_tables(scan, analyses)]
    inert = [set((analyses[p.study.name].get("_inputs") or {}).get("inert_inputs") or []) for p in pts]
    if inert:
        always = sorted(set.intersection(*inert))
        parts += [f"Could be fixed at every point (total index < 0.01 for every QoI): "
                  f"{', '.join(always) if always else 'none'}.", ""]
    if pts:
        parts += ["## Figures", ""]
        for q in _qois(analyses[pts[0].study.name]):
            png = plot_scan_qoi(scan, analyses, q, out / f"scan-{q}.png")
            parts += [f"![{q} against the scanned values]({png.name})", ""]
    (out / "analyses.json").write_text(json.dumps(dict(analyses), indent=1, default=str))
    (out / "scan.json").write_text(json.dumps({"scan": str(scan.path), "name": scan.name, "keys": list(scan.keys),
                                               "points": [{"study": p.study.name, "values": p.values}
                                                          for p in scan.points]}, indent=1, default=str))
    path = out / "report.md"
    path.write_text("\n".join(parts))
    log.info("scan report written to %s", path)
    return path
