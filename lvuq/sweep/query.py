"""Reading a study back: status counts, one row per sample, xarray view.

``lvuq status --store PATH [--study NAME] [--format text|json]`` and
``lvuq query --store PATH --study NAME [--format csv|json] [--role R]
[--status S]`` (SPEC 4.9), plus the Python API :func:`load_results`
(pandas) and :func:`open_dataset` (xarray).
"""

from __future__ import annotations

import difflib
import json
import sys
from pathlib import Path

import numpy as np

from lvuq.errors import InputError
from lvuq.sweep import store as st
from lvuq.sweep.design import ROLES

__all__ = ["status_counts", "load_results", "open_dataset", "status_cli", "query_cli"]


def status_counts(store_path: str | Path, study: str) -> dict:
    """``{"n_samples", "counts": {status: n}, "by_role": {role: {status: n}}}`` of one study."""
    a = st.read_arrays(store_path, study, ["status", "role"])
    attrs = st.read_attrs(store_path, study)
    by_role = {r: {s: int(np.sum((a["role"] == ri) & (a["status"] == si))) for si, s in enumerate(st.STATUS)}
               for ri, r in enumerate(ROLES)}
    counts = {s: int(np.sum(a["status"] == si)) for si, s in enumerate(st.STATUS)}
    return {"study": study, "model": attrs["model"], "n_samples": int(a["status"].shape[0]),
            "counts": counts, "by_role": by_role}


def load_results(store_path: str | Path, study: str):
    """One row per sample as a pandas DataFrame.

    Columns: ``sample``, ``role``, ``role_index``, ``status``, one per input
    (the study-file name), one per QoI, ``error``, ``wall_time`` (s),
    ``newton_iterations``, ``attempts``. QoIs are NaN unless the status is ok.
    """
    import pandas as pd

    a = st.read_arrays(store_path, study)
    n = a["status"].shape[0]
    cols = {"sample": np.arange(n), "role": np.array(ROLES, dtype=object)[a["role"]],
            "role_index": a["role_index"], "status": np.array(st.STATUS, dtype=object)[a["status"]]}
    for j, name in enumerate(a["input"]):
        cols[name] = a["x"][:, j]
    for j, name in enumerate(a["qoi"]):
        cols[name] = a["y"][:, j]
    cols.update(error=a["error"].astype(object), wall_time=a["wall_time"],
                newton_iterations=a["newton_iterations"], attempts=a["attempts"])
    return pd.DataFrame(cols)


def open_dataset(store_path: str | Path, study: str):
    """The study group as a labelled xarray Dataset (``x(sample, input)``, ``y(sample, qoi)``, ...)."""
    import xarray as xr

    st.open_study(store_path, study)  # a clear error for a missing store or study
    return xr.open_zarr(str(store_path), group=study, consolidated=False, chunks=None)


def _plain(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return None if not np.isfinite(v) else float(v)
    return v


def _choice(flag: str, value: str | None, allowed) -> str | None:
    if value is None or value in allowed:
        return value
    hint = difflib.get_close_matches(value, allowed, n=1)
    dym = f"did you mean {hint[0]!r}? " if hint else ""
    raise InputError(f"{flag} {value!r}: {dym}allowed: {', '.join(allowed)}")


def status_cli(args) -> int:
    """Handler of ``lvuq status``."""
    studies = [args.study] if args.study else st.list_studies(args.store)
    out = {s: status_counts(args.store, s) for s in studies}
    if args.format == "json":
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    if not studies:
        print(f"{args.store}: no studies")
    w = max(len(r) for r in ROLES + ("total",))
    for s, c in out.items():
        print(f"study {s} ({c['model']}): {c['n_samples']} samples")
        print("  " + "role".ljust(w) + "".join(f"{x:>9}" for x in st.STATUS))
        for r, row in c["by_role"].items():
            print("  " + r.ljust(w) + "".join(f"{row[x]:>9}" for x in st.STATUS))
        print("  " + "total".ljust(w) + "".join(f"{c['counts'][x]:>9}" for x in st.STATUS))
    return 0


def query_cli(args) -> int:
    """Handler of ``lvuq query``: CSV or JSON records on stdout."""
    role = _choice("--role", args.role, ROLES)
    status = _choice("--status", args.status, st.STATUS)
    df = load_results(args.store, args.study)
    if role:
        df = df[df["role"] == role]
    if status:
        df = df[df["status"] == status]
    if args.format == "json":
        records = [{k: _plain(v) for k, v in row.items()} for row in df.to_dict(orient="records")]
        json.dump(records, sys.stdout, indent=1)  # full float precision, NaN -> null
        sys.stdout.write("\n")
    else:
        df.to_csv(sys.stdout, index=False)
    return 0
