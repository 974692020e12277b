"""The Zarr v3 store of studies (format 1, see docs/store.md).

This module holds the store's vocabulary (status codes, per-sample arrays),
opening and reading, and the worker-side writes; creating and extending a
study group is :mod:`lvuq.sweep.prepare`, the KL basis and surrogates
attached to a study are :mod:`lvuq.sweep.attachments`. Worker side:
:func:`mark_running` and :func:`write_sample_result` write only the chunks of
their own sample, data first and ``status`` last. Read helpers return plain
numpy arrays and attribute dicts.
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from lvuq.errors import StoreError

__all__ = [
    "SAMPLE_ARRAYS",
    "consolidate",
    "FORMAT",
    "STATUS",
    "PENDING",
    "RUNNING",
    "OK",
    "FAILED",
    "open_store",
    "list_studies",
    "open_study",
    "read_attrs",
    "read_arrays",
    "read_status",
    "mark_running",
    "write_sample_result",
]

log = logging.getLogger(__name__)

FORMAT = 1
STATUS = ("pending", "running", "ok", "failed")
PENDING, RUNNING, OK, FAILED = range(4)
#: per-sample arrays: name -> (dtype, fill value, written by)
SAMPLE_ARRAYS = {
    "role": ("int8", 0, "driver"),
    "role_index": ("int64", -1, "driver"),
    "y": ("float64", np.nan, "worker"),
    "error": (str, "", "worker"),
    "wall_time": ("float64", np.nan, "worker"),
    "newton_iterations": ("int32", -1, "worker"),
    "attempts": ("int8", 0, "worker"),
    "finished_at": ("float64", np.nan, "worker"),
    "status": ("int8", PENDING, "worker"),
}


def open_store(store_path: str | Path, mode: str = "r"):
    """The root group of a store; StoreError if it is missing (mode "r"/"r+") or not a Zarr store."""
    import zarr
    from zarr.storage import LocalStore

    path = Path(store_path)
    if mode in ("r", "r+") and not (path / "zarr.json").is_file():
        raise StoreError(f"{path}: not a lvuq store (no zarr.json); run `lvuq run STUDY.toml --store {path}` first")
    try:
        # never trust consolidated metadata here: it is a read-only convenience for xarray
        return zarr.open_group(store=LocalStore(path, read_only=(mode == "r")), mode=mode, zarr_format=3,
                               use_consolidated=False)
    except Exception as exc:  # noqa: BLE001 - any zarr failure is a bad store for the user
        raise StoreError(f"{path}: cannot open as a Zarr v3 store: {exc}") from exc


def list_studies(store_path: str | Path) -> list[str]:
    """Names of the studies in a store (sorted)."""
    root = open_store(store_path, "r")
    return sorted(name for name, g in root.groups() if "spec_hash" in g.attrs)


def open_study(store_path: str | Path, study: str, mode: str = "r"):
    """The group of one study; StoreError naming the known studies if it does not exist."""
    root = open_store(store_path, mode)
    if study not in root or "spec_hash" not in root[study].attrs:
        known = list_studies(store_path)
        raise StoreError(f"{store_path}: no study {study!r}; studies in this store: {', '.join(known) or 'none'}")
    return root[study]


def read_attrs(store_path: str | Path, study: str) -> dict:
    """The attributes of a study group as a plain dict."""
    return dict(open_study(store_path, study).attrs)


def read_status(store_path: str | Path, study: str) -> np.ndarray:
    """Status codes of all samples, shape (n_samples,) int8."""
    return np.asarray(open_study(store_path, study)["status"][:])


def read_arrays(store_path: str | Path, study: str, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """All (or the named) arrays of a study as numpy arrays, plus ``input``/``qoi`` names."""
    import zarr

    g = open_study(store_path, study)
    names = names or ["x", "y", "role", "role_index", "status", "error", "wall_time",
                      "newton_iterations", "attempts", "finished_at"]
    with zarr.config.set({"codec_pipeline.batch_size": 64}):  # ~1.5x faster on many one-sample chunks
        out = {k: np.asarray(g[k][:]) for k in names}
    out["input"] = [str(s) for s in g["input"][:]]
    out["qoi"] = [str(s) for s in g["qoi"][:]]
    return out


def consolidate(store_path: str | Path, study: str) -> None:
    """Consolidate the store's metadata (driver only, after every metadata change of ``study``).

    Only ``xarray.open_zarr(store, group=study)`` reads it (from the root,
    fast and without a warning); lvuq itself always reads the arrays' own
    metadata, so stale consolidated metadata can never mislead a run.
    Workers change no metadata, so their writes never make it stale.
    """
    import warnings

    import zarr
    from zarr.storage import LocalStore

    log.debug("consolidating the metadata of %s after changes to %s", store_path, study)
    with warnings.catch_warnings():  # "not part of the Zarr v3 spec": known, xarray relies on it
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        zarr.consolidate_metadata(LocalStore(Path(store_path)), zarr_format=3)


# -------------------------------------------------------------- worker side
@functools.lru_cache(maxsize=32)
def _worker_arrays(store_path: str, study_name: str, n_samples: int) -> dict:
    import zarr
    from zarr.storage import LocalStore

    store = LocalStore(store_path)
    out = {name: zarr.open_array(store=store, path=f"{study_name}/{name}", mode="r+")
           for name, (_, _, who) in SAMPLE_ARRAYS.items() if who == "worker"}
    if out["status"].shape[0] != n_samples:
        raise StoreError(f"{store_path}/{study_name}: has {out['status'].shape[0]} samples, "
                         f"the task expected {n_samples}")
    return out


def sample_status(store_path: str | Path, study_name: str, i: int, n_samples: int) -> int:
    """Status code of one sample (worker side)."""
    return int(_worker_arrays(str(store_path), study_name, n_samples)["status"][i])


def mark_running(store_path: str | Path, study_name: str, i: int, n_samples: int) -> None:
    """Set sample i to "running" (worker side, its own chunk only)."""
    _worker_arrays(str(store_path), study_name, n_samples)["status"][i] = RUNNING


def write_sample_result(store_path: str | Path, study_name: str, i: int, n_samples: int, *,
                        y: Sequence[float], ok: bool, error: str = "", wall_time: float = float("nan"),
                        newton_iterations: int = -1, attempts: int = 1) -> None:
    """Write the result of sample i: QoIs, error, timings, attempts, then status last (worker side).

    Only the chunks of sample i are written, so workers never touch each
    other's data; a worker killed before the last write leaves the sample
    not done (pending or running), and it is run again.
    """
    a = _worker_arrays(str(store_path), study_name, n_samples)
    a["y"][i] = np.asarray(y, dtype=float)
    a["error"][i] = str(error)
    a["wall_time"][i] = float(wall_time)
    a["newton_iterations"][i] = int(newton_iterations)
    a["attempts"][i] = int(attempts)
    a["finished_at"][i] = time.time()
    a["status"][i] = OK if ok else FAILED
