"""Figures of the report (matplotlib's Agg canvas, imported lazily; pyplot is not used).

The margins are fixed (no constrained layout: its extra measuring pass of
every text was half of a figure's drawing time, ``benchmarks/bench_latency.py``).
:func:`render_png` draws a figure into PNG bytes, so that the figures of a
report can be drawn in parallel elsewhere (on the cluster's workers) and
written by the caller.

One PNG per scalar QoI: left, the surrogate's density with the mean, mean +- std
and the 95% prediction interval marked; right, bars of the main and total
Sobol indices per input. One PNG per vector QoI (a time series, a
pressure-volume curve): the mean with the mean +- 2 std band and, below, the
main Sobol index of each input along the components. For an adaptive design, the error history: the
selected surrogate's error of every QoI against the number of model runs,
with the target.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

__all__ = ["PLOTS", "plot_error_history", "plot_qoi", "plot_vector", "prefetch", "render_job", "render_png"]


def save_png(fig, path, dpi: int = 110):
    """Write a matplotlib figure as a PNG to ``path`` (folders made as needed) or a binary file object;
    returns ``path``."""
    if hasattr(path, "write"):
        fig.savefig(path, dpi=dpi, format="png")
        return path
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def render_png(plot: str, *args) -> bytes:
    """The PNG bytes of figure ``plot`` (a name of :data:`PLOTS`) drawn with ``args`` (all but the path)."""
    import io

    buf = io.BytesIO()
    PLOTS[plot](*args[:PLOT_PATH_ARG[plot]], buf, *args[PLOT_PATH_ARG[plot]:])
    return buf.getvalue()


def render_job(job: tuple) -> bytes:
    """``render_png(*job)`` for a job ``(plot name, args)``: a Dask task that draws one figure of a report."""
    plot, args = job
    return render_png(plot, *args)


def prefetch() -> None:
    """Import matplotlib's figure and Agg canvas and draw one text (fonts loaded), ahead of a report."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="mean $\\pm$ std")
    ax.bar([0], [1], label="main $S_i$")
    ax.legend(fontsize=8)  # a legend and mathtext: their fonts and parser loaded too
    fig.savefig(io.BytesIO(), format="png")  # drawn, and the PNG writer's image plugins loaded


def plot_qoi(name: str, entry: dict, path: str | Path, dpi: int = 110) -> Path:
    """Write the figure of one QoI (an entry of the analysis document) to ``path`` (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4))
    FigureCanvasAgg(fig)  # the Agg canvas, without touching pyplot's global backend
    tilted = len(entry.get("sobol_main") or {}) > 6
    fig.subplots_adjust(left=0.075, right=0.99, top=0.93, bottom=0.2 if tilted else 0.12, wspace=0.2)
    ax, bx = fig.subplots(1, 2, width_ratios=[1, 1.3])
    dens = entry.get("density") or {}
    x = np.asarray(dens.get("x") or [], dtype=float)
    pdf = np.asarray([np.nan if v is None else v for v in dens.get("pdf") or []], dtype=float)
    if x.size > 1 and np.isfinite(pdf).any():
        ax.plot(x, pdf, color="C0", label="density (KDE of surrogate samples)")
        ax.fill_between(x, pdf, alpha=0.15, color="C0")
    mean, std = entry.get("mean"), entry.get("std")
    if mean is not None:
        ax.axvline(mean, color="k", lw=1.5, label=f"mean {mean:.4g}")
        if std is not None:
            for sgn in (-1, 1):
                ax.axvline(mean + sgn * std, color="k", ls="--", lw=1,
                           label="mean $\\pm$ std" if sgn < 0 else None)
    lo, hi = (entry.get("pi95") or [None, None])[:2]
    if lo is not None and hi is not None:
        ax.axvspan(lo, hi, color="C1", alpha=0.08)
        for v in (lo, hi):
            ax.axvline(v, color="C1", ls=":", lw=1.5, label="PI95" if v == lo else None)
    ax.set_xlabel(name)
    ax.set_ylabel("probability density")
    what = "GP emulator" if entry.get("method") == "gp" else f"order {entry.get('order')}"
    ax.set_title(f"{name}: {what}, {entry.get('n_samples')} samples ({entry.get('method')})", fontsize=9)
    ax.legend(fontsize=8)

    main = entry.get("sobol_main") or {}
    total = entry.get("sobol_total") or {}
    names = list(main)
    pos = np.arange(len(names))
    vm = [main[n] if main[n] is not None else np.nan for n in names]
    vt = [total.get(n) if total.get(n) is not None else np.nan for n in names]
    bx.bar(pos - 0.2, vm, width=0.4, label="main $S_i$", color="C2")
    bx.bar(pos + 0.2, vt, width=0.4, label="total $S_i^T$", color="C3")
    bx.set_xticks(pos, names, rotation=45 if tilted else 0, ha="right" if tilted else "center", fontsize=8)
    bx.set_ylim(0, 1.05)
    bx.set_ylabel("Sobol index")
    bx.set_title(f"{name}: Sobol indices", fontsize=9)
    bx.legend(fontsize=8)
    return save_png(fig, path, dpi)


def plot_error_history(adaptive: dict, path: str | Path, dpi: int = 110) -> Path:
    """The error history of an adaptive design (the ``_adaptive`` document) as a PNG.

    One line per QoI: the selection error of its chosen surrogate (log scale)
    against the model runs (all roles) at each refit; the target dashed, the
    budget dotted.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.2))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.11, right=0.98, top=0.93, bottom=0.12)
    ax = fig.subplots()
    hist = adaptive.get("history") or []
    qois = list(hist[-1]["qois"]) if hist else []
    for k, q in enumerate(qois):
        runs = [e["n_runs"] for e in hist]
        err = [np.nan if e["qois"].get(q, {}).get("error") is None else e["qois"][q]["error"] for e in hist]
        ax.plot(runs, err, marker="o", ms=3, color=f"C{k}", label=q)
    target = adaptive.get("target_error")
    if target:
        ax.axhline(target, color="k", ls="--", lw=1, label=f"target {target:g}")
    if adaptive.get("max_samples"):
        ax.axvline(adaptive["max_samples"], color="0.4", ls=":", lw=1, label=f"budget {adaptive['max_samples']}")
    ax.set_yscale("log")
    ax.set_xlabel("model runs (collocation + validation + qmc)")
    ax.set_ylabel("selected surrogate's error (relative MSE)")
    ax.set_title(f"adaptive design: {adaptive.get('status', '')}", fontsize=9)
    ax.legend(fontsize=8)
    return save_png(fig, path, dpi)


def plot_vector(name: str, entries: list[dict], path: str | Path, axis: dict | None = None, dpi: int = 110) -> Path:
    """The figure of a vector QoI from the analysis entries of its components (in order), as a PNG.

    ``axis``: ``{"label", "values"}`` of the components' abscissa (default: the component index).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    def num(v):
        return np.nan if v is None else float(v)

    fig = Figure(figsize=(8, 6))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.95, bottom=0.09, hspace=0.08)
    ax, bx = fig.subplots(2, 1, sharex=True, height_ratios=[1.3, 1])
    values = (axis or {}).get("values") or list(range(len(entries)))
    t = np.asarray(values[:len(entries)], dtype=float)
    mean = np.array([num(e.get("mean")) for e in entries])
    std = np.array([num(e.get("std")) for e in entries])
    ax.plot(t, mean, color="C0", marker="o", ms=3, label="mean")
    ax.fill_between(t, mean - 2 * std, mean + 2 * std, color="C0", alpha=0.2, label="mean $\\pm$ 2 std")
    ax.set_ylabel(name)
    ax.set_title(f"{name}: mean and spread along its {len(entries)} components", fontsize=9)
    ax.legend(fontsize=8)
    inputs = list((entries[0].get("sobol_main") or {}) if entries else {})
    for k, x in enumerate(inputs):
        bx.plot(t, [num((e.get("sobol_main") or {}).get(x)) for e in entries], color=f"C{k % 10}",
                ls="-" if k < 10 else "--", label=x)
    bx.set_ylim(0, 1.05)
    bx.set_ylabel("main Sobol index")
    bx.set_xlabel((axis or {}).get("label") or "component")
    if inputs:
        bx.legend(fontsize=7, ncol=min(5, len(inputs)))
    return save_png(fig, path, dpi)


#: figure name -> its function, and the position of the ``path`` argument of each
PLOTS = {"qoi": plot_qoi, "vector": plot_vector, "error_history": plot_error_history}
PLOT_PATH_ARG = {"qoi": 2, "vector": 2, "error_history": 1}
