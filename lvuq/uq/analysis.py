"""Analysis of one study in the store: surrogates, statistics, Sobol indices, QMC check.

:func:`analyze_study` returns the JSON document of ``lvuq analyze`` (SPEC 4.9):
an object keyed by QoI name, each entry with the chosen ``order``,
``n_samples``, ``method``, ``terms``, ``validation_error``, ``loo_error``,
``mean``, ``std``, ``cov``, ``pi95``, ``skewness``, ``kurtosis`` (excess),
``qmc_std``, ``qmc_rel_diff``, ``sobol_main``, ``sobol_total`` and every
model-selection ``candidates`` entry, plus the top-level key ``_study`` (name,
model, inputs, sample counts per role and status, failure reasons). Numbers
that are undefined (NaN) are ``null``. It also writes the chosen surrogates
to ``<study>/surrogates/<qoi>`` (driver side), which :func:`load_surrogate`
reads back.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import sys
from pathlib import Path

import numpy as np

from lvuq.errors import StoreError
from lvuq.sweep.design import ROLES
from lvuq.sweep.store import FAILED, OK, STATUS
from lvuq.uq.pce import Surrogate
from lvuq.uq.qmc import qmc_check
from lvuq.uq.selection import QMC, StudyData, select_surrogates
from lvuq.uq.sobol import sobol_mapping
from lvuq.uq.statistics import surrogate_statistics

__all__ = ["analyze_cli", "analyze_study", "fit_study", "load_study_data", "load_surrogate", "store_surrogates",
           "write_surrogates", "clean_json"]

log = logging.getLogger(__name__)



def clean_json(obj):
    """A copy of obj with numpy scalars as Python numbers and NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def load_study_data(store_path: str | Path, study: str) -> tuple[StudyData, dict]:
    """Samples (as :class:`StudyData`) and group attributes of one study."""
    from lvuq.sweep import store as st

    attrs = st.read_attrs(store_path, study)
    arr = st.read_arrays(store_path, study, ["x", "y", "role", "role_index", "status", "error"])
    design = attrs.get("design", {})
    data = StudyData(x=arr["x"], y=arr["y"], role=arr["role"], role_index=arr["role_index"],
                     status=arr["status"], inputs=list(attrs["inputs"]),
                     qois=list(attrs.get("qois") or arr["qoi"]),
                     orders=list(design.get("orders", [1, 2, 3])),
                     oversampling=list(design.get("oversampling", [1, 2, 3, 4])),
                     name=study, error=arr["error"])
    return data, attrs


def _counts(data: StudyData) -> dict:
    out = {}
    for code, role in enumerate(ROLES):
        m = data.role == code
        out[role] = {s: int(np.sum(m & (data.status == k))) for k, s in enumerate(STATUS)}
        out[role]["nonfinite"] = int(np.sum(m & (data.status == OK) & ~data.usable))
    return out


def _reasons(data: StudyData, top: int = 5) -> dict:
    if data.error is None:
        return {}
    failed = data.status == FAILED
    msgs = [str(e).splitlines()[0][:200] if str(e) else "(no reason)" for e in data.error[failed]]
    return dict(collections.Counter(msgs).most_common(top))


def analyze_data(data: StudyData, sparse: str = "none", rng=0,
                 n_surrogate_samples: int = 100_000) -> tuple[dict, dict[str, Surrogate]]:
    """The analysis document and the chosen surrogates from the samples of a study.

    Parameters
    ----------
    rng
        Seed or numpy Generator of the surrogate samples (PI95, density, and
        skewness/kurtosis when not by quadrature); one child stream per QoI.
    """
    counts = _counts(data)
    failed = sum(c["failed"] for c in counts.values())
    not_done = sum(c["pending"] + c["running"] for c in counts.values())
    if failed:
        log.warning("study %s: %d failed samples are masked", data.name, failed)
    if not_done:
        log.warning("study %s: %d samples are not done yet; analysing the rest", data.name, not_done)
    selected = select_surrogates(data, sparse)
    if isinstance(rng, np.random.Generator):
        gens = rng.spawn(len(data.qois))
    else:
        gens = [np.random.default_rng(s) for s in np.random.SeedSequence(rng).spawn(len(data.qois))]
    qmc_rows = (data.role == QMC) & data.usable
    out: dict = {}
    surrogates: dict[str, Surrogate] = {}
    for k, name in enumerate(data.qois):
        sel = selected[name]
        s: Surrogate = sel["surrogate"]
        stats = surrogate_statistics(s, n_surrogate_samples, rng=gens[k])
        main, total = sobol_mapping(data.input_names, s.multi_indices, s.coefficients)
        chosen = next(c for c in sel["candidates"] if c["chosen"])
        entry = {
            "order": s.order,
            "oversampling": chosen["oversampling"],
            "n_samples": s.n_samples,
            "n_masked": chosen["n_masked"],
            "method": s.method,
            "terms": int(s.coefficients.size),
            "selected_by": sel["criterion"],
            "validation_error": s.errors.get("validation_error"),
            "loo_error": s.errors.get("loo_error"),
        }
        entry.update({key: stats[key] for key in ("mean", "std", "cov", "pi95", "skewness",
                                                   "kurtosis", "moments_method")})
        entry.update(qmc_check(data.y[qmc_rows, k], stats["mean"], stats["std"]))
        entry["sobol_main"] = main
        entry["sobol_total"] = total
        entry["candidates"] = sel["candidates"]
        entry["density"] = stats["density"]
        out[name] = entry
        surrogates[name] = s
    out["_study"] = {
        "name": data.name,
        "inputs": data.input_names,
        "qois": list(data.qois),
        "n_samples": int(len(data.role)),
        "counts": counts,
        "failed": failed,
        "not_done": not_done,
        "failure_reasons": _reasons(data),
        "sparse": sparse,
    }
    return clean_json(out), surrogates


def write_surrogates(store_path: str | Path, study: str, surrogates: dict[str, Surrogate],
                     qoi_attrs: dict | None = None) -> None:
    """Write surrogates to ``<study>/surrogates/<qoi>`` (driver side; replaces old ones)."""
    from lvuq.sweep import store as st

    g = st.open_study(store_path, study, mode="a")
    sg = g.require_group("surrogates")
    for name, s in surrogates.items():
        if name in sg:
            del sg[name]
        q = sg.create_group(name)
        q.create_array("multi_indices", shape=s.multi_indices.shape, dtype="int64",
                       dimension_names=["term", "input"])
        q.create_array("coefficients", shape=s.coefficients.shape, dtype="float64",
                       dimension_names=["term"])
        q["multi_indices"][:] = s.multi_indices
        q["coefficients"][:] = s.coefficients
        attrs = {"qoi": name, "order": s.order, "n_samples": s.n_samples, "method": s.method,
                 "inputs": s.inputs, "mean": s.mean, "variance": s.variance}
        attrs.update(s.errors)
        attrs.update((qoi_attrs or {}).get(name, {}))
        q.attrs.update(clean_json(attrs))
    st.consolidate(store_path, study)


def load_surrogate(store_path: str | Path, study: str, qoi: str) -> Surrogate:
    """The surrogate of one QoI written by :func:`analyze_study`."""
    from lvuq.sweep import store as st

    g = st.open_study(store_path, study)
    # a surrogate counts once its attributes (written last) are there; else its writing was interrupted
    known = sorted(k for k, q in g["surrogates"].groups() if "inputs" in q.attrs) if "surrogates" in g else []
    if qoi not in known:
        raise StoreError(f"{store_path}/{study}: no surrogate for QoI {qoi!r}; surrogates: "
                         f"{', '.join(known) or 'none (run lvuq analyze first)'}")
    q = g["surrogates"][qoi]
    a = dict(q.attrs)
    errors = {k: (float("nan") if a.get(k) is None else float(a[k]))
              for k in ("loo_error", "validation_error", "loo_corrected") if k in a}
    return Surrogate(np.asarray(q["multi_indices"][:]), np.asarray(q["coefficients"][:]),
                     list(a["inputs"]), int(a["order"]), int(a["n_samples"]), errors, a["method"])


def analyze_study(store_path: str | Path, study: str, sparse: str = "none", write: bool = True,
                  rng=0) -> dict:
    """Analyse one study of a store (SPEC 3, 4.9); see the module docstring.

    Parameters
    ----------
    store_path
        The Zarr store.
    study
        Study (group) name.
    sparse
        ``"none"``, ``"omp"`` or ``"lars"`` (see :func:`lvuq.uq.selection.select_surrogates`).
    write
        Write the chosen surrogates into the store (driver side only).
    rng
        Seed of the surrogate samples.
    """
    out, surrogates = fit_study(store_path, study, sparse=sparse, rng=rng)
    if write:
        store_surrogates(store_path, study, out, surrogates)
    return out


def fit_study(store_path: str | Path, study: str, sparse: str = "none", rng=0) -> tuple[dict, dict]:
    """The analysis document and the chosen surrogates of a study; writes nothing.

    Safe to run as a Dask task: the driver then writes the surrogates with
    :func:`store_surrogates` (only the driver changes the store's metadata).
    """
    data, attrs = load_study_data(store_path, study)
    out, surrogates = analyze_data(data, sparse=sparse, rng=rng)
    out["_study"]["model"] = attrs.get("model")
    return out, surrogates


def store_surrogates(store_path: str | Path, study: str, analysis: dict, surrogates: dict) -> None:
    """Write the surrogates of :func:`fit_study` into the study group (driver side)."""
    write_surrogates(store_path, study, surrogates,
                     {n: {"oversampling": analysis[n].get("oversampling")} for n in surrogates})


def analyze_cli(args) -> int:
    """Handler of ``lvuq analyze``: JSON (without the density grids) or Markdown on stdout."""
    from lvuq.uq.report import format_selection, format_tables

    analysis = analyze_study(args.store, args.study, sparse=getattr(args, "sparse", "none"))
    if args.format == "markdown":
        sys.stdout.write(format_tables(analysis) + "\n" + format_selection(analysis) + "\n")
        return 0
    doc = {k: ({kk: vv for kk, vv in v.items() if kk != "density"} if k != "_study" else v)
           for k, v in analysis.items()}
    json.dump(doc, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
