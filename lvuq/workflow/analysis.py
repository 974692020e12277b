"""Analysis of one study in the store: read its samples, analyse them, keep the surrogates.

:func:`analyze_study` returns the JSON document of ``lvuq analyze``: the per-QoI entries of :func:`lvuq.uq.analysis.analyze_data` plus the
top-level keys ``_inputs`` (inputs that could be fixed) and ``_study`` (name,
model, inputs, sample counts per role and status, failure reasons). It also
writes the chosen surrogates to ``<study>/surrogates/<qoi>`` through the
store's API (:mod:`lvuq.sweep.attachments`, driver side), which
:func:`load_surrogate` reads back.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
from pathlib import Path

import numpy as np

from lvuq.jsonsafe import to_json
from lvuq.sweep import attachments
from lvuq.sweep import store as st
from lvuq.sweep.samples import ROLES
from lvuq.uq.adaptive import candidate_rule
from lvuq.uq.analysis import analyze_data
from lvuq.uq.gp import GPSurrogate
from lvuq.uq.pce import Surrogate
from lvuq.uq.selection import StudyData

__all__ = ["analyze_study", "fit_study", "load_study_data", "load_surrogate", "low_fidelity", "merge_parts",
           "sample_summary", "store_surrogates", "write_surrogates"]

log = logging.getLogger(__name__)

_COLLOCATION, _VALIDATION, _QMC = (ROLES.index(r) for r in ("collocation", "validation", "qmc"))


def _study_data(arr: dict, attrs: dict, name: str) -> StudyData:
    design = attrs.get("design", {})
    role = np.asarray(arr["role"])
    return StudyData(x=arr["x"], y=arr["y"], usable=np.asarray(arr["status"]) == st.OK,
                     collocation_index=np.where(role == _COLLOCATION, arr["role_index"], -1),
                     validation=role == _VALIDATION, qmc=role == _QMC,
                     inputs=list(attrs["inputs"]), qois=list(attrs.get("qois") or arr["qoi"]),
                     orders=list(design.get("orders", [1, 2, 3])),
                     oversampling=list(design.get("oversampling", [1, 2, 3, 4])), name=name,
                     candidate_rule=candidate_rule(design), surrogates=tuple(design.get("surrogates") or ("pce",)))


def load_study_data(store_path: str | Path, study: str) -> tuple[StudyData, dict, dict]:
    """The samples of one study (:class:`StudyData`), the group attributes and the raw
    ``role``/``status``/``error`` arrays (for the counts of :func:`sample_summary`)."""
    attrs = st.read_attrs(store_path, study)
    arr = st.read_arrays(store_path, study, ["x", "y", "role", "role_index", "status", "error"])
    return _study_data(arr, attrs, study), attrs, arr


def sample_summary(arr: dict, top: int = 5) -> dict:
    """Counts per role and status, failures, samples not done and the most frequent failure reasons."""
    role, status, y = np.asarray(arr["role"]), np.asarray(arr["status"]), np.asarray(arr["y"])
    usable = (status == st.OK) & np.all(np.isfinite(y.reshape(len(status), -1)), axis=1)
    counts = {}
    for code, r in enumerate(ROLES):
        m = role == code
        counts[r] = {s: int(np.sum(m & (status == k))) for k, s in enumerate(st.STATUS)}
        counts[r]["nonfinite"] = int(np.sum(m & (status == st.OK) & ~usable))
    failed = status == st.FAILED
    msgs = [str(e).splitlines()[0][:200] if str(e) else "(no reason)" for e in np.asarray(arr["error"])[failed]]
    return {"n_samples": int(len(status)), "counts": counts, "failed": int(failed.sum()),
            "not_done": int(np.sum((status == st.PENDING) | (status == st.RUNNING))),
            "failure_reasons": dict(collections.Counter(msgs).most_common(top))}


def fit_study(store_path: str | Path, study: str, sparse: str = "none", rng=0,
              part: tuple[int, int] | None = None) -> tuple[dict, dict]:
    """The analysis document and the chosen surrogates of a study; writes nothing.

    Safe to run as a Dask task: the driver then writes the surrogates with
    :func:`store_surrogates` (only the driver changes the store's metadata).
    ``part`` ``(k, n)``: only every n-th QoI from the k-th (:func:`lvuq.uq.analysis.analyze_data`);
    :func:`merge_parts` joins the n parts.
    """
    data, attrs, arr = load_study_data(store_path, study)
    summary = sample_summary(arr)
    if summary["failed"]:
        log.warning("study %s: %d failed samples are masked", study, summary["failed"])
    if summary["not_done"]:
        log.warning("study %s: %d samples are not done yet; analysing the rest", study, summary["not_done"])
    correction = (attrs.get("spec") or {}).get("correction")
    low = low_fidelity(store_path, study, data, correction["low_fidelity"], sparse) if correction else None
    out, surrogates = analyze_data(data, sparse=sparse, rng=rng, low=low, part=part)
    out["_study"] = to_json({"name": study, "model": attrs.get("model"), "inputs": data.input_names,
                             "qois": list(data.qois), "sparse": sparse, **summary})
    if attrs.get("adaptive"):  # the error history of an adaptive design (lvuq.workflow.adaptive)
        out["_adaptive"] = to_json(attrs["adaptive"])
    return out, surrogates


def merge_parts(parts: list[tuple[dict, dict]]) -> tuple[dict, dict]:
    """The analysis and surrogates of a study from those of its parts (:func:`fit_study` with
    ``part = (k, n)`` for k = 0..n-1): the QoIs in the study's order, the inputs inert for all of them."""
    first = parts[0][0]
    entries = {k: v for doc, _ in parts for k, v in doc.items() if not k.startswith("_")}
    surrogates = {k: v for _, sur in parts for k, v in sur.items()}
    qois = first["_study"]["qois"]
    out = {q: entries[q] for q in qois}
    inert = [i for i in first["_inputs"]["inert_inputs"] if all(i in doc["_inputs"]["inert_inputs"] for doc, _ in parts)]
    out["_inputs"] = dict(first["_inputs"], inert_inputs=inert)
    out.update({k: v for k, v in first.items() if k.startswith("_") and k != "_inputs"})
    return out, {q: surrogates[q] for q in qois}


def low_fidelity(store_path: str | Path, study: str, data: StudyData, low: str, sparse: str = "none") -> tuple:
    """The cheaper study's surrogates and values at ``data``'s inputs, for :func:`analyze_data` (``low``).

    Its stored surrogates when it was analysed, else fitted now (the same
    deterministic choice); its values are its own samples where it has one at
    the same inputs (nested sequences of one design), else its surrogate.
    """
    from lvuq.errors import StoreError
    from lvuq.uq.correction import low_at, same_inputs

    where = f"{store_path}/{study}: [correction] low_fidelity = {low!r}"
    if low not in st.list_studies(store_path):
        raise StoreError(f"{where}: no such study in this store; run the cheaper study first")
    lo_data, _, _ = load_study_data(store_path, low)
    if not same_inputs(lo_data.inputs, data.inputs) or list(lo_data.qois) != list(data.qois):
        raise StoreError(f"{where}: its inputs or QoIs differ from this study's ({', '.join(lo_data.input_names)}"
                         f" vs {', '.join(data.input_names)}); a correction needs the same inputs and QoIs")
    try:
        lo = {q: load_surrogate(store_path, low, q) for q in data.qois}
    except (KeyError, FileNotFoundError, StoreError):
        lo = fit_study(store_path, low, sparse=sparse)[1]
    emulated = [q for q in data.qois if lo[q].kind == "gp"]
    if emulated:  # the discrepancy is added to a PCE: the cheap study's best PCE for those QoIs
        log.warning("%s: its Gaussian-process emulators of %s are not corrected; its best PCE is used instead",
                    where, ", ".join(emulated))
        pce = analyze_data(dataclasses.replace(lo_data, surrogates=("pce",)), sparse=sparse, rng=0)[1]
        lo.update({q: pce[q] for q in emulated})
    y_lo, found = low_at(data.x, lo_data.x, lo_data.y, lo_data.usable, [lo[q] for q in data.qois])
    used = data.usable & (data.collocation | data.validation)
    return lo, y_lo, {"low_fidelity": low, "from_samples": int(np.sum(found & used)),
                      "from_surrogate": int(np.sum(~found & used)), "pce_instead_of_gp": emulated}


def write_surrogates(store_path: str | Path, study: str, surrogates: dict,
                     qoi_attrs: dict | None = None) -> None:
    """Write surrogates (PCE or Gaussian-process emulator) to ``<study>/surrogates/<qoi>`` (driver side;
    replaces old ones)."""
    items = {}
    for name, s in surrogates.items():
        attrs = {"qoi": name, "kind": s.kind, "order": s.order, "n_samples": s.n_samples, "method": s.method,
                 "inputs": s.inputs}
        if s.kind == "gp":
            attrs.update(s.hyperparameters(), length_scales=s.length.tolist())
            arrays = {"z": s.z, "y": s.y}
        else:
            attrs.update(mean=s.mean, variance=s.variance)
            arrays = {"multi_indices": s.multi_indices, "coefficients": s.coefficients}
        attrs.update(s.errors)
        attrs.update((qoi_attrs or {}).get(name, {}))
        items[name] = (arrays, attrs)
    attachments.write_surrogates(store_path, study, items)


def store_surrogates(store_path: str | Path, study: str, analysis: dict, surrogates: dict) -> None:
    """Write the surrogates of :func:`fit_study` into the study group (driver side)."""
    write_surrogates(store_path, study, surrogates,
                     {n: {"oversampling": analysis[n].get("oversampling")} for n in surrogates})


def load_surrogate(store_path: str | Path, study: str, qoi: str) -> Surrogate | GPSurrogate:
    """The surrogate of one QoI written by :func:`analyze_study` (a PCE or a Gaussian-process emulator)."""
    arrays, a = attachments.read_surrogate(store_path, study, qoi)
    errors = {k: (float("nan") if a.get(k) is None else float(a[k]))
              for k in ("loo_error", "validation_error", "loo_corrected") if k in a}
    if a.get("kind", "pce") == "gp":
        return GPSurrogate(list(a["inputs"]), arrays["z"], arrays["y"], np.asarray(a["length_scales"], float),
                           float(a["amplitude"]), float(a["noise"]), a["kernel"], errors,
                           float(a.get("log_marginal_likelihood") or float("nan")))
    return Surrogate(arrays["multi_indices"], arrays["coefficients"], list(a["inputs"]), int(a["order"]),
                     int(a["n_samples"]), errors, a["method"])


def analyze_study(store_path: str | Path, study: str, sparse: str = "none", write: bool = True,
                  rng=0) -> dict:
    """Analyse one study of a store; see the module docstring.

    Parameters
    ----------
    store_path
        The Zarr store.
    study
        Study (group) name.
    sparse
        ``"none"``, ``"omp"`` or ``"lars"`` (see :func:`lvuq.uq.selection.select_surrogates`).
    write
        Write the chosen surrogates into the store, under the study's lease; skipped
        with a warning while another driver holds it (the analysis is returned all the same).
    rng
        Seed of the surrogate samples.
    """
    from lvuq.errors import StudyBusyError
    from lvuq.sweep.lease import study_lease

    out, surrogates = fit_study(store_path, study, sparse=sparse, rng=rng)
    if write:
        try:
            with study_lease(store_path, study):
                store_surrogates(store_path, study, out, surrogates)
        except StudyBusyError as exc:
            log.warning("surrogates not stored: %s", exc)
    return out
