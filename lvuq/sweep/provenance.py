"""Which run recorded each sample: run records (driver) and per-sample provenance (workers).

A *run* is one ``lvuq run`` (one call of :func:`lvuq.sweep.runner.run_samples`)
that submitted samples. The driver appends a record to the study group's
attribute ``runs`` before submitting anything and completes it at the end
(:func:`begin_run`, :func:`end_run`): ``index``, ``id`` (random hex),
``host`` (the driver's), ``user``, ``pid``, ``lvuq_version``, ``python``,
``started`` / ``ended`` (unix time; ``ended`` is null for a run that was
killed), ``cluster`` (scheduler address and cluster class), ``submitted``,
``batch`` (samples per task), and at the end ``ok`` / ``failed`` / ``lost``.
The record also maps the Dask workers' addresses to their host names
(``hosts``, asked at the start and the end of the run). Workers write per
sample ``run`` (the record's index), ``worker`` (the Dask worker's address,
:func:`worker_identity`) and ``finished_at``; the start is ``finished_at -
wall_time``. Two arrays more per sample and no more: each is one chunk write
per task. :func:`sample_provenance` joins them into the query's columns.
After the analysis and report, :func:`record_phases` adds to the run's record
where the time of the whole command went (``phases``: name -> start, end,
seconds since ``process_start``, the unix time the driver process started).
"""

from __future__ import annotations

import getpass
import os
import socket
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from lvuq.sweep import store as st

__all__ = ["begin_run", "end_run", "record_phases", "run_records", "sample_provenance", "worker_identity"]


def run_records(attrs: dict) -> list[dict]:
    """The run records of a study (its group attributes), oldest first."""
    return [dict(r) for r in attrs.get("runs", [])]


def _cluster(client) -> dict:
    out = {}
    if client is None:
        return out
    try:
        out["scheduler"] = client.scheduler.address
        out["workers"] = len(client.scheduler_info(n_workers=-1).get("workers", {}))
    except Exception:  # noqa: BLE001 - provenance must never stop a run
        pass
    cluster = getattr(client, "cluster", None)
    out["kind"] = type(cluster).__name__ if cluster is not None else "external scheduler"
    return out


def _hosts(client) -> dict:
    try:
        return {str(k): str(v) for k, v in client.run(socket.gethostname).items()}
    except Exception:  # noqa: BLE001 - provenance must never stop a run
        return {}


def begin_run(store_path: str | Path, study: str, *, client=None, submitted: int = 0,
              batch: int | None = None) -> int:
    """Append a run record to the study (driver only) and return its index."""
    from lvuq.sweep.lease import study_lease

    with study_lease(store_path, study):  # the caller's lease, checked: still held
        return _begin_run(store_path, study, client, submitted, batch)


def _begin_run(store_path, study: str, client, submitted: int, batch: int | None) -> int:
    import lvuq

    g = st.open_study(store_path, study, "r+")
    runs = run_records(dict(g.attrs))
    try:
        user = getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name in some containers
        user = ""
    rec = {"index": len(runs), "id": uuid.uuid4().hex[:12], "host": socket.gethostname(), "user": user,
           "pid": os.getpid(), "lvuq_version": lvuq.__version__, "python": sys.version.split()[0],
           "started": time.time(), "ended": None, "cluster": _cluster(client), "submitted": int(submitted),
           "batch": batch, "hosts": _hosts(client) if client is not None else {}}
    g.attrs["runs"] = runs + [rec]
    st.consolidate(store_path, study)
    return rec["index"]


def end_run(store_path: str | Path, study: str, index: int, client=None, **fields) -> None:
    """Complete run record ``index`` with its end time and ``fields`` (counts, batch) (driver only)."""
    from lvuq.sweep.lease import study_lease

    hosts = _hosts(client) if client is not None else {}
    with study_lease(store_path, study):  # the caller's lease, checked: still held
        g = st.open_study(store_path, study, "r+")
        runs = run_records(dict(g.attrs))
        runs[index].update(fields, hosts=dict(runs[index].get("hosts", {}), **hosts), ended=time.time())
        g.attrs["runs"] = runs
        st.consolidate(store_path, study)


def record_phases(store_path: str | Path, study: str, index: int, phases: dict, origin: float) -> None:
    """Put the timeline of the command (``phases``: name -> {start, end, seconds} in s since ``origin``,
    the unix time the driver process started) into run record ``index`` (driver only)."""
    g = st.open_study(store_path, study, "r+")
    runs = run_records(dict(g.attrs))
    if not 0 <= index < len(runs):
        return
    runs[index].update(phases=phases, process_start=float(origin))
    g.attrs["runs"] = runs
    st.consolidate(store_path, study)


def worker_identity() -> str:
    """The Dask worker address of the calling process ("" outside a worker)."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return ""


def _address_host(address: str) -> str:
    rest = address.split("://", 1)[-1]
    return rest.rsplit(":", 1)[0].strip("[]") if rest else ""


def sample_provenance(arrays: dict, attrs: dict) -> dict[str, np.ndarray]:
    """Per-sample provenance columns: ``run_id``, ``lvuq_version``, ``host``, ``worker``,
    ``started_at``, ``finished_at`` (unix s); empty / NaN for samples no run recorded.

    ``host`` is the worker's host name recorded by the run (its address's host
    for a worker that joined and left between the run's start and end);
    ``started_at`` is ``finished_at - wall_time``."""
    runs = run_records(attrs)
    run = np.asarray(arrays["run"], dtype=np.int64)
    ids = np.array([r["id"] for r in runs] + [""], dtype=object)
    versions = np.array([r.get("lvuq_version", "") for r in runs] + [""], dtype=object)
    idx = np.where((run >= 0) & (run < len(runs)), run, len(runs))
    workers = np.asarray(arrays["worker"]).astype(object)
    hosts = {}
    for r in runs:
        hosts.update(r.get("hosts", {}))
    names = {w: hosts.get(w) or _address_host(w) for w in set(workers.tolist())}
    finished = np.asarray(arrays["finished_at"], dtype=float)
    return {"run_id": ids[idx], "lvuq_version": versions[idx],
            "host": np.array([names[w] for w in workers.tolist()], dtype=object), "worker": workers,
            "started_at": finished - np.asarray(arrays["wall_time"], dtype=float), "finished_at": finished}
