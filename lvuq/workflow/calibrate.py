"""``lvuq calibrate CALIBRATION.toml``: the posterior of a stored study's inputs given observed QoIs.

:func:`run_calibration` validates the calibration file against the store
(:func:`lvuq.workflow.calibrationfile.load_calibration`: nothing is written
for bad input), builds the forward model from the study's chosen surrogates
(PCE or Gaussian-process emulator per QoI column, :func:`forward_model`),
adds each surrogate's mean squared validation error to its observation's
noise variance (:func:`surrogate_variance`), samples the posterior
(:func:`lvuq.uq.calibration.run_chains`) and writes the chains block by
block to the store's group ``calibrations/<name>`` (:func:`read_chains`,
:func:`calibration_records`). A killed calibration resumes from its stored
chains; a calibration file that no longer matches its stored chains (other
data, prior, walkers, seed, or re-analysed surrogates) is refused. Then the
posterior predictive of every QoI, the optional posterior check with the
study's own model (:mod:`lvuq.workflow.calibcheck`) and the report
(:mod:`lvuq.workflow.calibreport`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from lvuq.errors import StoreError
from lvuq.jsonsafe import to_json
from lvuq.sweep import attachments
from lvuq.sweep import store as st
from lvuq.uq.calibration import Chains, Posterior, priors, run_chains, summarize
from lvuq.uq.pce import basis_matrix
from lvuq.workflow.analysis import load_study_data, load_surrogate
from lvuq.workflow.calibrationfile import PV_QOI, Calibration, load_calibration, pv_pressures, qoi_columns

__all__ = ["GROUP", "calibration_records", "forward_model", "read_chains", "run_calibration", "surrogate_variance"]

log = logging.getLogger(__name__)

#: The store's group of the calibrations: ``calibrations/<name>``.
GROUP = "calibrations"
#: Posterior samples drawn for the predictive bands (at most).
PREDICTIVE_SAMPLES = 4000


def forward_model(surrogates: list) -> Callable[[np.ndarray], np.ndarray]:
    """``x (n, d) -> (n, m)``: the surrogates' values, PCEs with the same basis evaluated with one basis matrix."""
    groups: dict[bytes, list[int]] = {}
    for j, s in enumerate(surrogates):
        if s.kind == "pce":
            groups.setdefault(s.multi_indices.tobytes() + str(s.multi_indices.shape).encode(), []).append(j)
    stacked = [(surrogates[js[0]].multi_indices, surrogates[js[0]].recurrence(),
                np.column_stack([surrogates[j].coefficients for j in js]), js) for js in groups.values()]
    others = [j for j, s in enumerate(surrogates) if s.kind != "pce"]

    def forward(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        out = np.empty((x.shape[0], len(surrogates)))
        for alphas, rec, coef, js in stacked:
            out[:, js] = basis_matrix(x, alphas, rec) @ coef
        for j in others:
            out[:, j] = surrogates[j].evaluate(x)
        return out

    return forward


def surrogate_variance(data, surrogates: dict, columns: list[str]) -> np.ndarray:
    """Mean squared error (QoI units^2) of each column's surrogate on the study's validation samples; without
    them its LOO error times the variance of the collocation values."""
    k_of = {q: k for k, q in enumerate(data.qois)}
    val = data.validation & data.usable
    col = data.collocation & data.usable
    out = []
    for c in columns:
        k, s = k_of[c], surrogates[c]
        if val.sum() >= 2:
            out.append(float(np.mean((data.y[val, k] - s.evaluate(data.x[val])) ** 2)))
        else:
            loo = s.errors.get("loo_error")
            out.append(float(loo) * float(np.var(data.y[col, k], ddof=1)) if loo is not None and np.isfinite(loo)
                       else 0.0)
    return np.asarray(out)


def _digest(store: Path, study: str, columns: list[str]) -> str:
    """sha256 of the stored surrogates of ``columns`` (a re-analysis changes it)."""
    h = hashlib.sha256()
    for c in columns:
        arrays, attrs = attachments.read_surrogate(store, study, c)
        h.update(json.dumps(to_json(attrs), sort_keys=True).encode())
        for k in sorted(arrays):
            h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()


def _spec_hash(cal: Calibration, study_hash: str, digest: str) -> str:
    text = json.dumps(to_json(dict(cal.spec(), study_spec_hash=study_hash, surrogates=digest)), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------ the store
def _group(store: Path, name: str, mode: str = "r"):
    root = st.open_store(store, mode)
    if mode == "r":
        if GROUP not in root or name not in root[GROUP]:
            return None
        return root[GROUP][name]
    return root.require_group(GROUP).require_group(name)


def read_chains(store: str | Path, name: str) -> tuple[Chains | None, dict]:
    """The stored chains of calibration ``name`` (None when there are none) and the group's attributes."""
    g = _group(Path(store), name)
    if g is None or "spec_hash" not in g.attrs:
        return None, {} if g is None else dict(g.attrs)
    attrs = dict(g.attrs)
    n = int(attrs.get("n_steps", 0))
    if n == 0:
        return None, attrs
    return Chains(np.asarray(g["coords"][:n]), np.asarray(g["log_prob"][:n]), np.asarray(attrs["accepted"], np.int64),
                  attrs["random_state"]), attrs


def _create(store: Path, cal: Calibration, spec_hash: str, attrs: dict, names: list[str]) -> None:
    g = _group(store, cal.name, "a")
    for key in list(g.array_keys()):
        del g[key]
    w, k, b = cal.walkers, len(names), cal.check_every
    g.create_array("coords", shape=(0, w, k), chunks=(b, w, k), dtype="float64",
                   dimension_names=["step", "walker", "parameter"], attributes={"coordinates": "standard"})
    g.create_array("log_prob", shape=(0, w), chunks=(b, w), dtype="float64", dimension_names=["step", "walker"])
    st.update_attrs(g, to_json(dict(attrs, n_steps=0, accepted=[0] * w, parameters=names, spec_hash=spec_hash)))
    st.consolidate(store, GROUP)


def _append(store: Path, name: str, block: Chains, first: int) -> None:
    """Write one block of steps (data first, then ``n_steps`` and the generator state: a block a kill cut short
    is not counted and is sampled again)."""
    g = _group(store, name, "a")
    n1 = first + block.steps
    for key, data in (("coords", block.coords), ("log_prob", block.log_prob)):
        arr = g[key]
        arr.resize((n1,) + arr.shape[1:])
        arr[first:n1] = data
    acc = np.asarray(g.attrs["accepted"], dtype=np.int64) + block.accepted
    st.update_attrs(g, {"n_steps": n1, "accepted": acc.tolist(), "random_state": block.random_state,
                        "updated": time.time()})


def calibration_records(store: str | Path, name: str):
    """The stored chains as a pandas DataFrame: ``step``, ``walker``, ``log_prob``, ``burn_in`` and one column
    per sampled input (input units)."""
    import pandas as pd

    chains, attrs = read_chains(store, name)
    if chains is None:
        root = st.open_store(store)
        known = sorted(root[GROUP].group_keys()) if GROUP in root else []
        raise StoreError(f"{store}: no calibration {name!r} with stored chains; calibrations: {', '.join(known) or 'none'}")
    post = Posterior(lambda x: np.zeros((len(x), 1)), [0.0], [1.0], attrs["inputs"],
                     priors(attrs["inputs"], attrs.get("prior")))
    n, w, k = chains.coords.shape
    x = post.to_inputs(chains.coords.reshape(-1, k))[:, post.free]
    cols = {"step": np.repeat(np.arange(n), w), "walker": np.tile(np.arange(w), n),
            "log_prob": chains.log_prob.reshape(-1), "burn_in": np.repeat(np.arange(n) < int(attrs.get("burn", 0)), w)}
    cols.update({p: x[:, i] for i, p in enumerate(attrs["parameters"])})
    return pd.DataFrame(cols)


# ------------------------------------------------------------------ the run
def _prepare(cal: Calibration):
    """Everything the sampling needs, read from the store (nothing written)."""
    data, attrs, _ = load_study_data(cal.store, cal.study)
    have = set(attachments.surrogate_names(cal.store, cal.study))
    columns = [o.qoi for o in cal.observations]
    surrogates = {q: load_surrogate(cal.store, cal.study, q) for q in data.qois if q in have}
    noise = np.array([o.std for o in cal.observations]) ** 2
    err = surrogate_variance(data, surrogates, columns)
    post = Posterior(forward_model([surrogates[c] for c in columns]), [o.value for o in cal.observations],
                     noise + err, data.inputs, priors(data.inputs, cal.narrowing))
    digest = _digest(cal.store, cal.study, columns)
    return data, attrs, surrogates, post, err, _spec_hash(cal, attrs["spec_hash"], digest)


def run_calibration(path: str | Path, report_dir: str | Path | None = None, progress: Callable[[str], None] | None = None,
                    **connect_options) -> dict:
    """Run (or resume) a calibration; returns its document (see :mod:`lvuq.workflow.calibreport`).

    Parameters
    ----------
    path
        The calibration file.
    report_dir
        Where the report goes (default ``calibration-<name>`` next to the store).
    progress
        Called with one line of progress text (default: the module logger).
    connect_options
        The cluster of the posterior check (``workers``, ``scheduler``, ... as for ``lvuq run``).
    """
    from lvuq.workflow import calibcheck, calibreport

    report = progress or log.info
    t0 = time.perf_counter()
    cal = load_calibration(path)
    data, attrs, surrogates, post, err, spec_hash = _prepare(cal)
    check = calibcheck.plan(cal, attrs, connect_options) if cal.check_samples else None  # refused before writing
    previous, stored = read_chains(cal.store, cal.name)
    if stored.get("spec_hash") not in (None, spec_hash):
        raise StoreError(f"{cal.store}/{GROUP}/{cal.name}: {cal.path} differs from the stored calibration (data, "
                         "prior, chains, seed or the study's surrogates); use another [calibration] name")
    if previous is None:
        _create(cal.store, cal, spec_hash, {"calibration_file": str(cal.path), "study": cal.study,
                                            "study_spec_hash": attrs["spec_hash"], "inputs": data.inputs,
                                            "prior": cal.narrowing, "spec": cal.spec(), "status": "running"},
                post.names)
        report(f"calibration {cal.name!r}: {len(cal.observations)} observations, {len(post.names)} inputs, "
               f"{cal.walkers} walkers")
    else:
        report(f"calibration {cal.name!r}: resuming from {previous.steps} stored steps")
    start = post.start(cal.walkers, np.random.default_rng(cal.seed)) if previous is None else None
    t_sample = time.perf_counter()
    chains, diag = run_chains(post, start, cal.seed, cal.max_steps, cal.target_ess, cal.check_every, previous,
                              checkpoint=lambda block, first: _append(cal.store, cal.name, block, first))
    sample_time = time.perf_counter() - t_sample
    status = "converged" if diag["converged"] else "max_steps"
    g = _group(cal.store, cal.name, "a")
    st.update_attrs(g, to_json({"status": status, "burn": diag["burn"], "tau": diag["tau"], "ess": diag["ess"]}))
    st.consolidate(cal.store, GROUP)
    if status != "converged":
        report(f"calibration {cal.name!r}: {chains.steps} steps (the most allowed) give a smallest ESS of "
               f"{float(np.min(diag['ess'])):.0f} < {cal.target_ess:g}; raise [sampler] steps to continue")
    doc = calibreport.document(cal, data, surrogates, post, err, chains, diag, status, summarize(post, chains, diag))
    doc["sampler"].update(sample_time=sample_time, resumed_from=previous.steps if previous is not None else 0)
    pv = qoi_columns(list(data.qois), PV_QOI)
    if len(pv) > 1:
        try:
            doc["pv_pressures_kpa"] = pv_pressures(attrs, len(pv))
        except KeyError:  # a user model's curve without its pressures: no curve figure unless observed
            pass
    if check is not None:
        doc["check"] = calibcheck.run_check(cal, check, post, chains, diag, surrogates, report)
    dest = Path(report_dir) if report_dir else cal.store.parent / f"calibration-{cal.name}"
    doc["report"] = str(calibreport.write_report(doc, post, chains, diag, dest))
    doc["wall_time"] = time.perf_counter() - t0
    return doc
