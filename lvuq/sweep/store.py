"""The Zarr v3 store of studies (format 1, see docs/store.md).

Driver side: :func:`prepare_study` creates a study group (attributes, arrays
with ``dimension_names``, one sample per chunk) or checks that the study file
still matches it and extends it (resize, new rows). Worker side:
:func:`mark_running` and :func:`write_sample_result` write only the chunks of
their own sample, data first and ``status`` last. Read helpers return plain
numpy arrays and attribute dicts.
"""

from __future__ import annotations

import functools
import json
import logging
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from lvuq.errors import StoreError
from lvuq.sweep.design import ROLES, design_rows, role_counts

__all__ = [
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
    "prepare_study",
    "read_attrs",
    "read_arrays",
    "read_status",
    "mark_running",
    "write_sample_result",
    "write_kl",
    "read_kl",
    "has_kl",
]

log = logging.getLogger(__name__)

FORMAT = 1
STATUS = ("pending", "running", "ok", "failed")
PENDING, RUNNING, OK, FAILED = range(4)
_FLAGS = {
    "status": {"flag_values": list(range(4)), "flag_meanings": " ".join(STATUS)},
    "role": {"flag_values": list(range(3)), "flag_meanings": " ".join(ROLES)},
}
#: per-sample arrays: name -> (dtype, fill value, written by)
_SAMPLE_ARRAYS = {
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


# -------------------------------------------------------------- driver side
def _counts(attrs: Mapping) -> dict[str, int]:
    return {r: int(attrs["design"]["counts"][r]) for r in ROLES}


def _attrs(study, spec_hash: str, counts: dict[str, int]) -> dict:
    import lvuq

    design = dict(study.spec()["design"], n_collocation=counts["collocation"], counts=counts)
    return {"lvuq_format": FORMAT, "lvuq_version": lvuq.__version__, "study": study.name,
            "model": study.model, "spec": study.spec(), "spec_hash": spec_hash,
            "inputs": [dict(s) for s in study.inputs], "fixed": dict(study.fixed), "qois": study.qois,
            "design": design, "random_field": study.random_field, "n_samples": sum(counts.values()),
            "study_file": str(study.path), "updated": time.time()}


#: Samples per shard of the driver-written per-sample arrays (``sample``, ``x``, ``role``,
#: ``role_index``): still one sample per chunk, but one file per shard, which makes
#: creating and reading large designs 2-3x faster. Worker-written arrays are not
#: sharded: two workers must never rewrite the same file.
SHARD = 1024


def _create_arrays(g, study, n: int) -> None:
    d, q = len(study.inputs), len(study.qois)
    g.create_array("sample", shape=(n,), chunks=(1,), shards=(SHARD,), dtype="int64", fill_value=-1,
                   dimension_names=["sample"], attributes={"written_by": "driver"})
    g.create_array("input", shape=(d,), dtype=str, fill_value="", dimension_names=["input"])
    g.create_array("qoi", shape=(q,), dtype=str, fill_value="", dimension_names=["qoi"])
    g["input"][:] = np.array(study.input_names)
    g["qoi"][:] = np.array(study.qois)
    g.create_array("x", shape=(n, d), chunks=(1, d), shards=(SHARD, d), dtype="float64", fill_value=np.nan,
                   dimension_names=["sample", "input"], attributes={"written_by": "driver"})
    for name, (dtype, fill, who) in _SAMPLE_ARRAYS.items():
        shape, chunks, dims = ((n, q), (1, q), ["sample", "qoi"]) if name == "y" else ((n,), (1,), ["sample"])
        shards = (SHARD,) + chunks[1:] if who == "driver" else None
        g.create_array(name, shape=shape, chunks=chunks, shards=shards, dtype=dtype, fill_value=fill,
                       dimension_names=dims, attributes={"written_by": who, **_FLAGS.get(name, {})})


def _write_rows(g, study, start: int, rows) -> None:
    stop = start + len(rows)
    if stop == start:
        return
    g["x"][start:stop] = rows.x
    g["role"][start:stop] = rows.role
    g["role_index"][start:stop] = rows.role_index
    g["sample"][start:stop] = np.arange(start, stop)


def _spec_diff(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            out += _spec_diff(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else str(k))
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [d for i, (a, b) in enumerate(zip(old, new)) for d in _spec_diff(a, b, f"{prefix}[{i}]")]
    return [] if json.dumps(old, sort_keys=True) == json.dumps(new, sort_keys=True) else [prefix]


def consolidate(store_path: str | Path, study: str) -> None:
    """Consolidate the store's metadata (driver only, after every metadata change of ``study``).

    Only ``xarray.open_zarr(store, group=study)`` reads it (from the root,
    fast and without a warning); lvuq itself always reads the arrays' own
    metadata, so stale consolidated metadata can never mislead a run.
    Workers change no metadata, so their writes never make it stale.
    """
    import zarr
    from zarr.storage import LocalStore

    import warnings

    log.debug("consolidating the metadata of %s after changes to %s", store_path, study)
    with warnings.catch_warnings():  # "not part of the Zarr v3 spec": known, xarray relies on it
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        zarr.consolidate_metadata(LocalStore(Path(store_path)), zarr_format=3)


def prepare_study(store_path: str | Path, study, spec_hash: str | None = None, kl=None) -> dict:
    """Create the study group, or check and extend an existing one (driver only); see :func:`_prepare`.

    The group's metadata is consolidated afterwards (:func:`consolidate`).
    """
    attrs = _prepare(store_path, study, spec_hash, kl)
    consolidate(store_path, study.name)
    return attrs


def _prepare(store_path: str | Path, study, spec_hash: str | None = None, kl=None) -> dict:
    """Create the study group, or check and extend an existing one (driver only).

    Returns the group attributes after the call. Raises StoreError (one line)
    if the group holds a different study (spec hash) or the study file would
    shrink the design; a pure extension (more collocation, validation or qmc
    samples of the same sequences) resizes the arrays and appends rows, keeping
    every existing row. ``kl`` (an object with ``eigenvalues`` and ``modes``)
    is stored in ``<study>/kl`` before the group is marked complete.
    """
    spec_hash = spec_hash or study.spec_hash()
    store_path = Path(store_path)
    if store_path.exists() and not (store_path / "zarr.json").is_file():
        raise StoreError(f"{store_path}: exists and is not a Zarr store; choose another --store")
    root = open_store(store_path, "a")
    want = role_counts(study)
    if study.name in root and "spec_hash" not in root[study.name].attrs:
        log.warning("%s/%s: removing a study group whose creation was interrupted", store_path, study.name)
        del root[study.name]
    if study.name not in root:
        g = root.create_group(study.name)
        rows = design_rows(study)
        _create_arrays(g, study, len(rows))
        _write_rows(g, study, 0, rows)
        if kl is not None:
            write_kl(store_path, study.name, kl.eigenvalues, kl.modes, _kl_attrs(study, kl))
        g.attrs.update(_attrs(study, spec_hash, want))  # last: marks the group complete
        return dict(g.attrs)
    g = root[study.name]
    attrs = dict(g.attrs)
    where = f"{store_path}/{study.name}"
    if attrs.get("lvuq_format") != FORMAT:
        raise StoreError(f"{where}: store format {attrs.get('lvuq_format')!r}, this lvuq reads format {FORMAT}")
    if attrs["spec_hash"] != spec_hash:
        changed = _spec_diff(_unhashed(attrs["spec"]), _unhashed(study.spec())) or ["model.mesh (file content)"]
        raise StoreError(f"{where}: the study file {study.path} differs from the stored study in "
                         f"{', '.join(changed[:5])}; only extending [design] (orders, oversampling, validation, "
                         f"qmc) is allowed - use a new study name or another --store")
    if kl is not None and not has_kl(store_path, study.name):  # only into the study it belongs to
        write_kl(store_path, study.name, kl.eigenvalues, kl.modes, _kl_attrs(study, kl))
    have = _counts(attrs)
    for role in ROLES:
        if want[role] < have[role]:
            key = {"collocation": "design.orders/oversampling"}.get(role, f"design.{role}")
            raise StoreError(f"{where}: {key} asks for {want[role]} {role} samples, fewer than the "
                             f"{have[role]} already in the study; a study can only be extended")
    n_old = int(attrs["n_samples"])
    if want == have:
        if attrs["spec"] != study.spec():
            g.attrs.update({"spec": study.spec(), "design": dict(attrs["design"], **study.spec()["design"])})
        return dict(g.attrs)
    rows = design_rows(study, have)
    old = design_rows(study, None)  # the existing rows must regenerate bit for bit
    stored = np.asarray(g["x"][:n_old])
    key_old = {(int(r), int(k)): j for j, (r, k) in enumerate(zip(old.role, old.role_index))}
    idx = [key_old[(int(r), int(k))] for r, k in zip(g["role"][:n_old], g["role_index"][:n_old])]
    if not np.array_equal(old.x[idx], stored):
        raise StoreError(f"{where}: the design sequences no longer reproduce the stored samples "
                         "(different scipy/numpy?); cannot extend this study")
    n_new = n_old + len(rows)
    for name, arr in g.arrays():
        if arr.metadata.dimension_names and arr.metadata.dimension_names[0] == "sample":
            arr.resize((n_new,) + arr.shape[1:])
    _write_rows(g, study, n_old, rows)
    g.attrs.update(_attrs(study, spec_hash, want))
    log.info("%s: extended from %d to %d samples", where, n_old, n_new)
    return dict(g.attrs)


def _kl_attrs(study, kl) -> dict:
    out = {k: v for k, v in (study.random_field or {}).items()}
    for k in ("fraction_below", "threshold", "fraction", "tol", "rank", "total_variance", "residual",
              "volume", "method", "timings"):
        v = getattr(kl, k, None)
        if isinstance(v, (int, float, str, dict, list, np.floating, np.integer)):
            out[k] = v.item() if isinstance(v, np.generic) else v
    return out


def _unhashed(spec: dict) -> dict:
    spec = json.loads(json.dumps(spec))
    for k in ("orders", "oversampling", "validation", "qmc"):
        spec.get("design", {}).pop(k, None)
    spec["inputs"] = [s for s in spec.get("inputs", []) if not s["name"].startswith("eta_")]
    for k in ("delay", "call_log"):
        spec.get("model", {}).pop(k, None)
    if spec.get("random_field"):
        spec["random_field"].pop("n_kl", None)
    return spec


def write_kl(store_path: str | Path, study_name: str, eigenvalues: np.ndarray, modes: np.ndarray,
             attrs: Mapping | None = None) -> None:
    """Store a KL basis in ``<study>/kl`` (driver only).

    ``eigenvalues (rank,)``: all computed, decreasing (rad^2 cm^3); ``modes
    (n_vertices, n_kl)``: the retained eigenfunctions at the vertices; ``n_kl`` in
    the attributes. No pickles.
    """
    root = open_store(store_path, "a")
    g = root.require_group(study_name).require_group("kl")
    ev = np.asarray(eigenvalues, dtype=float)
    md = np.asarray(modes, dtype=float)
    g.create_array("eigenvalues", shape=ev.shape, dtype="float64", dimension_names=["eigen"], overwrite=True)
    g.create_array("modes", shape=md.shape, dtype="float64", dimension_names=["vertex", "kl"],
                   chunks=(min(md.shape[0], 65536), md.shape[1]), overwrite=True)
    g["eigenvalues"][:] = ev
    g["modes"][:] = md
    g.attrs.update(dict(attrs or {}, n_kl=int(md.shape[1])))


def has_kl(store_path: str | Path, study_name: str) -> bool:
    """Whether the study group holds a complete KL basis."""
    if not (Path(store_path) / "zarr.json").is_file():
        return False
    root = open_store(store_path, "r")
    if study_name not in root or "spec_hash" not in root[study_name].attrs:  # no or an unfinished group
        return False
    return "kl" in root[study_name] and "n_kl" in root[study_name]["kl"].attrs


@functools.lru_cache(maxsize=8)
def read_kl(store_path: str, study_name: str, spec_hash: str = "") -> tuple[np.ndarray, np.ndarray, dict]:
    """(eigenvalues (rank,), modes (n_vertices, n_kl), attrs) of a stored KL basis; cached per process.

    ``spec_hash`` is part of the cache key, so a long-lived worker never reuses
    the basis of a deleted and recreated study of the same name.
    """
    g = open_study(store_path, study_name)["kl"]
    return np.asarray(g["eigenvalues"][:]), np.asarray(g["modes"][:]), dict(g.attrs)


# -------------------------------------------------------------- worker side
@functools.lru_cache(maxsize=32)
def _worker_arrays(store_path: str, study_name: str, n_samples: int) -> dict:
    import zarr
    from zarr.storage import LocalStore

    store = LocalStore(store_path)
    out = {name: zarr.open_array(store=store, path=f"{study_name}/{name}", mode="r+")
           for name, (_, _, who) in _SAMPLE_ARRAYS.items() if who == "worker"}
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
