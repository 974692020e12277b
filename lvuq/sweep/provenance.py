"""Which run recorded each sample: run records (driver) and per-sample provenance (workers).

A *run* is one ``lvuq run`` (one call of :func:`lvuq.sweep.runner.run_samples`)
that submitted samples. The driver appends a record to the study group's
attribute ``runs`` before submitting anything and completes it at the end
(:func:`begin_run`, :func:`end_run`): ``index``, ``id`` (random hex),
``host`` (the driver's), ``user``, ``pid``, ``lvuq_version``, ``python``,
``started`` / ``ended`` (unix time; ``ended`` is null for a run that was
killed), ``cluster`` (scheduler address and cluster class), ``submitted``,
``batch`` (samples per task), and at the end ``ok`` / ``failed`` / ``lost``.
Workers write per sample ``run`` (the record's index), ``host``, ``worker``
(the Dask worker's address), ``started_at`` and ``finished_at``
(:func:`worker_identity`). :func:`sample_provenance` joins the two for queries.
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

__all__ = ["begin_run", "end_run", "run_records", "sample_provenance", "worker_identity"]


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


def begin_run(store_path: str | Path, study: str, *, client=None, submitted: int = 0,
              batch: int | None = None) -> int:
    """Append a run record to the study (driver only) and return its index."""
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
           "batch": batch}
    g.attrs["runs"] = runs + [rec]
    st.consolidate(store_path, study)
    return rec["index"]


def end_run(store_path: str | Path, study: str, index: int, **fields) -> None:
    """Complete run record ``index`` with its end time and ``fields`` (counts, batch) (driver only)."""
    g = st.open_study(store_path, study, "r+")
    runs = run_records(dict(g.attrs))
    runs[index].update(fields, ended=time.time())
    g.attrs["runs"] = runs
    st.consolidate(store_path, study)


def worker_identity() -> tuple[str, str]:
    """``(host name, Dask worker address)`` of the calling process (address "" outside a worker)."""
    try:
        from distributed import get_worker

        address = get_worker().address
    except (ImportError, ValueError):
        address = ""
    return socket.gethostname(), address


def sample_provenance(arrays: dict, attrs: dict) -> dict[str, np.ndarray]:
    """Per-sample provenance columns: ``run_id``, ``lvuq_version``, ``host``, ``worker``,
    ``started_at``, ``finished_at`` (unix s); empty / NaN for samples no run recorded."""
    runs = run_records(attrs)
    run = np.asarray(arrays["run"], dtype=np.int64)
    ids = np.array([r["id"] for r in runs] + [""], dtype=object)
    versions = np.array([r.get("lvuq_version", "") for r in runs] + [""], dtype=object)
    idx = np.where((run >= 0) & (run < len(runs)), run, len(runs))
    return {"run_id": ids[idx], "lvuq_version": versions[idx],
            "host": np.asarray(arrays["host"]).astype(object), "worker": np.asarray(arrays["worker"]).astype(object),
            "started_at": np.asarray(arrays["started_at"], dtype=float),
            "finished_at": np.asarray(arrays["finished_at"], dtype=float)}
