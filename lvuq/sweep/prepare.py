"""Creating and extending a study group (driver only, see docs/store.md).

:func:`prepare_study` creates a study group (attributes, arrays with
``dimension_names``, one sample per chunk) or checks that the study still
matches the stored one and extends it (resize, new rows). The study is any
object with ``name``, ``model``, ``path``, ``inputs``, ``input_names``,
``fixed``, ``qois``, ``random_field``, ``spec()`` and ``unhashed(spec)``
(:class:`lvuq.workflow.study.Study`); the design is any object with
``counts`` (role -> number of samples wanted) and ``rows(have)`` (the rows to
append to a design that has ``have[role]`` samples; all rows for None),
:class:`lvuq.workflow.design.StudyDesign`.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from lvuq.errors import StoreError
from lvuq.stophook import stop_point
from lvuq.sweep.attachments import has_kl, write_kl
from lvuq.sweep.samples import ROLES
from lvuq.sweep.store import (FORMAT, PROVENANCE_ARRAYS, SAMPLE_ARRAYS, SHARD, STATUS, consolidate, open_store,
                              update_attrs)

__all__ = ["MAX_BLOCK", "SHARD", "block_size", "prepare_study", "refuse_changed"]

log = logging.getLogger(__name__)

_FLAGS = {
    "status": {"flag_values": list(range(len(STATUS))), "flag_meanings": " ".join(STATUS)},
    "role": {"flag_values": list(range(len(ROLES))), "flag_meanings": " ".join(ROLES)},
}


def _counts(attrs: Mapping) -> dict[str, int]:
    return {r: int(attrs["design"]["counts"][r]) for r in ROLES}


def _attrs(study, spec_hash: str, counts: dict[str, int]) -> dict:
    """The study group's attributes; ``spec_hash`` is stored, never recomputed here."""
    import lvuq

    design = dict(study.spec()["design"], n_collocation=counts["collocation"], counts=counts)
    return {"lvuq_format": FORMAT, "lvuq_version": lvuq.__version__, "study": study.name,
            "model": study.model, "spec": study.spec(), "spec_hash": spec_hash,
            "inputs": [dict(s) for s in study.inputs], "fixed": dict(study.fixed), "qois": study.qois,
            "qoi_sizes": dict(getattr(study, "qoi_sizes", {})), "qoi_axes": dict(getattr(study, "qoi_axes", {})),
            "design": design, "random_field": study.random_field, "n_samples": sum(counts.values()),
            "study_file": str(study.path), "updated": time.time()}


#: Largest block (samples per chunk of the worker-written arrays).
MAX_BLOCK = 1024


def block_size(model: str, n_samples: int, batch: int | None = None) -> int:
    """Samples per chunk of the worker-written arrays of a new study (fixed for its lifetime).

    The model kind decides (:meth:`lvuq.models.ModelKind.block_size`): 1 for
    the LV and user models (each sample written as soon as it is done); for the
    analytic models the largest power of two <= min(1024, n_samples // 64,
    batch): big studies get few, large chunk files, small ones keep enough
    blocks for the tasks to balance over the workers.

    >>> block_size("lv", 100000), block_size("ishigami", 100268), block_size("ishigami", 40)
    (1, 1024, 1)
    >>> block_size("ishigami", 100268, batch=100)
    64
    """
    from lvuq.models import get_kind

    return min(MAX_BLOCK, get_kind(model).block_size(n_samples, batch))


def _create_arrays(g, study, n: int, block: int) -> None:
    d, q = len(study.inputs), len(study.qois)
    dshard = (block * -(-SHARD // block),) if block < SHARD else None
    g.create_array("sample", shape=(n,), chunks=(block,), shards=dshard, dtype="int64", fill_value=-1,
                   dimension_names=["sample"], attributes={"written_by": "driver"})
    g.create_array("input", shape=(d,), dtype=str, fill_value="", dimension_names=["input"])
    g.create_array("qoi", shape=(q,), dtype=str, fill_value="", dimension_names=["qoi"])
    g["input"][:] = np.array(study.input_names)
    g["qoi"][:] = np.array(study.qois)
    g.create_array("x", shape=(n, d), chunks=(block, d), shards=dshard and dshard + (d,), dtype="float64",
                   fill_value=np.nan, dimension_names=["sample", "input"], attributes={"written_by": "driver"})
    for name in SAMPLE_ARRAYS:
        _create_sample_array(g, name, n, q, block, dshard)


def _create_sample_array(g, name: str, n: int, q: int, block: int, dshard) -> None:
    dtype, fill, who = SAMPLE_ARRAYS[name]
    shape, chunks, dims = ((n, q), (block, q), ["sample", "qoi"]) if name == "y" else ((n,), (block,), ["sample"])
    shards = dshard if who == "driver" else None  # worker-written: one file per block, never shared
    g.create_array(name, shape=shape, chunks=chunks, shards=shards, dtype=dtype, fill_value=fill,
                   dimension_names=dims, attributes={"written_by": who, **_FLAGS.get(name, {})})


def _upgrade_format_1(g, store_path: Path, name: str) -> None:
    """Add the provenance arrays (fill values) to a format-1 study: block 1, format 2 (expanded first)."""
    from lvuq.sweep.compact import expand_study

    where = f"{store_path}/{name}"
    expand_study(store_path, name)  # `lvuq compact` may have compacted it
    n, q = int(g["status"].shape[0]), int(g["y"].shape[1])
    if g["status"].chunks[0] != 1:
        raise StoreError(f"{where}: a format-1 study whose samples are not one per chunk; cannot upgrade it")
    log.warning("%s: upgrading a format-1 study to format 2 (adding the provenance arrays)", where)
    for name in PROVENANCE_ARRAYS:
        if name not in g:
            _create_sample_array(g, name, n, q, 1, None)
    update_attrs(g, {"lvuq_format": FORMAT, "block": 1})


def _refuse_changed(where: str, study, attrs: Mapping, spec_hash: str) -> None:
    if attrs["spec_hash"] != spec_hash:
        changed = (_spec_diff(study.unhashed(attrs["spec"]), study.unhashed(study.spec()))
                   or ["model.mesh (file content)"])
        raise StoreError(f"{where}: the study file {study.path} differs from the stored study in "
                         f"{', '.join(changed[:5])}; only extending [design] (orders, oversampling, validation, "
                         f"qmc) is allowed - use a new study name or another --store")


def refuse_changed(store_path: str | Path, study, spec_hash: str) -> None:
    """StoreError (one line naming the changed keys) if the store holds ``study`` with another spec hash.

    Reads only (no lease): a changed study file is refused before a driver takes the lease.
    """
    from lvuq.sweep.store import list_studies, read_attrs

    if (Path(store_path) / "zarr.json").is_file() and study.name in list_studies(store_path):
        _refuse_changed(f"{store_path}/{study.name}", study, read_attrs(store_path, study.name), spec_hash)


def _clear_unfinished(folder: Path) -> None:
    """Empty a study group whose creation was interrupted (no ``spec_hash``), keeping its lease."""
    import shutil

    from lvuq.sweep.lease import LEASE

    stale = [e for e in folder.iterdir() if e.name not in ("zarr.json", LEASE)]
    if stale:
        log.warning("%s: removing a study group whose creation was interrupted", folder)
    for entry in stale:
        shutil.rmtree(entry) if entry.is_dir() else entry.unlink()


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


def prepare_study(store_path: str | Path, study, spec_hash: str, design, kl=None) -> dict:
    """Create the study group, or check and extend an existing one (driver only); see :func:`_prepare`.

    The group's metadata is consolidated afterwards (:func:`consolidate`).
    """
    from lvuq.sweep.lease import study_lease

    with study_lease(store_path, study.name):
        attrs = _prepare(store_path, study, spec_hash, design, kl)
        consolidate(store_path, study.name)
    return attrs


def _prepare(store_path: str | Path, study, spec_hash: str, design, kl=None) -> dict:
    """Create the study group, or check and extend an existing one (driver only).

    Returns the group attributes after the call. Raises StoreError (one line)
    if the group holds a different study (spec hash) or the study file would
    shrink the design; a pure extension (more collocation, validation or qmc
    samples of the same sequences) resizes the arrays and appends rows, keeping
    every existing row. ``kl`` (an object with ``eigenvalues`` and ``modes``)
    is stored in ``<study>/kl`` before the group is marked complete.
    """
    store_path = Path(store_path)
    if store_path.exists() and not (store_path / "zarr.json").is_file():
        raise StoreError(f"{store_path}: exists and is not a Zarr store; choose another --store")
    root = open_store(store_path, "a")
    want = dict(design.counts)
    if study.name in root and "spec_hash" not in root[study.name].attrs:
        _clear_unfinished(store_path / study.name)
    if study.name not in root or "spec_hash" not in root[study.name].attrs:
        g = root.require_group(study.name)
        rows = design.rows(None)
        block = block_size(study.model, len(rows), getattr(getattr(study, "design", None), "batch", None))
        _create_arrays(g, study, len(rows), block)
        _write_rows(g, study, 0, rows)
        stop_point("prepare.created")
        if kl is not None:
            write_kl(store_path, study.name, kl.eigenvalues, kl.modes, _kl_attrs(study, kl))
        update_attrs(g, dict(_attrs(study, spec_hash, want), block=block, runs=[]))  # last: marks it complete
        return dict(g.attrs)
    g = root[study.name]
    attrs = dict(g.attrs)
    where = f"{store_path}/{study.name}"
    if attrs.get("lvuq_format") not in (1, FORMAT):
        raise StoreError(f"{where}: store format {attrs.get('lvuq_format')!r}, this lvuq reads formats 1 and "
                         f"{FORMAT} - use the lvuq version that wrote it")
    _refuse_changed(where, study, attrs, spec_hash)
    if kl is not None and not has_kl(store_path, study.name):  # only into the study it belongs to
        write_kl(store_path, study.name, kl.eigenvalues, kl.modes, _kl_attrs(study, kl))
    have = _counts(attrs)
    for role in ROLES:
        if want[role] < have[role]:
            key = {"collocation": "design.orders/oversampling"}.get(role, f"design.{role}")
            raise StoreError(f"{where}: {key} asks for {want[role]} {role} samples, fewer than the "
                             f"{have[role]} already in the study; a study can only be extended")
    if attrs.get("lvuq_format") == 1 and attrs["spec_hash"] == spec_hash:
        _upgrade_format_1(g, store_path, study.name)
    n_old = int(attrs["n_samples"])
    written = np.asarray(g["role_index"][:n_old]) >= 0  # rows a killed driver left unwritten: role_index -1
    if not written.all():
        n_old = int(np.argmin(written))  # rows are appended in order: everything from the first hole is redone
        roles = np.asarray(g["role"][:n_old])
        have = {r: int(np.sum(roles == c)) for c, r in enumerate(ROLES)}
        log.warning("%s: rows from %d on were left unwritten by an interrupted run; writing them again", where, n_old)
    if want == have:
        if attrs["spec"] != study.spec():
            update_attrs(g, {"spec": study.spec(), "design": dict(attrs["design"], **study.spec()["design"])})
        return dict(g.attrs)
    rows = design.rows(have)
    old = design.rows(None)  # the existing rows must regenerate bit for bit
    stored = np.asarray(g["x"][:n_old])
    key_old = {(int(r), int(k)): j for j, (r, k) in enumerate(zip(old.role, old.role_index))}
    idx = [key_old[(int(r), int(k))] for r, k in zip(g["role"][:n_old], g["role_index"][:n_old])]
    if not np.array_equal(old.x[idx], stored):
        raise StoreError(f"{where}: the design sequences no longer reproduce the stored samples "
                         "(different scipy/numpy?); cannot extend this study")
    n_new = n_old + len(rows)
    from lvuq.sweep.compact import expand_study

    expand_study(store_path, study.name)  # new rows are written by workers: the live layout
    for name, arr in g.arrays():
        if arr.metadata.dimension_names and arr.metadata.dimension_names[0] == "sample":
            arr.resize((n_new,) + arr.shape[1:])
            stop_point("prepare.resized")
    _write_rows(g, study, n_old, rows)
    stop_point("prepare.rows")
    update_attrs(g, _attrs(study, spec_hash, want))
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


