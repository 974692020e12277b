"""Compaction: a finished study's per-sample arrays merged into large shards (driver only).

While a study runs, every worker-written array has one chunk file per block
of samples (:mod:`lvuq.sweep.store`), so that tasks never share a file. Once
the study is finished, :func:`compact_study` rewrites each per-sample array
(dimension ``sample`` first) with Zarr v3 sharding: inner chunks of
:data:`COMPACT_CHUNK` samples in shards of :data:`COMPACT_SHARD` samples, and
the ``v2`` chunk-key encoding, whose shard files (``0``, ``1`` or ``0.0``, ...)
sit at the array's root and never collide with the live layout's ``c/...``
chunk files. Extending or resuming a compacted study first runs the inverse,
:func:`expand_study`, back to the live layout.

Protocol of one array (a crash at any moment leaves a readable store):

1. the array is read whole and written with the new layout into
   ``<study>/_compacting/<name>`` (a scratch group);
2. the new layout's data files are renamed into ``<study>/<name>/``, beside
   the old ones, which the array's current ``zarr.json`` still describes;
3. ``os.replace`` of the new ``zarr.json`` over the old one: the switch, one
   atomic rename - before it readers see the old layout, after it the new;
4. the old layout's files are deleted, then the scratch copy.

Before the first switch the root's consolidated metadata (read only by
xarray) is removed, and the store is consolidated again at the end, so xarray
never reads a stale layout (a store left mid-compaction opens unconsolidated).
:func:`recover` (run first by both functions) deletes the files that the
current ``zarr.json`` of each array does not describe and the scratch group;
rerunning the same command then finishes the work.

Per-role compaction (:mod:`lvuq.sweep.runner`: a big role finished while
others still run) is :func:`compact_study` with ``keep_live``: a Zarr array
has one chunk grid, so the whole study is compacted and an empty staging
group (:data:`lvuq.sweep.store.STAGING`, live layout) is created for the
rows still to run, which workers then write. Every later compaction or
expansion merges the staged rows: they are read through the overlay, written
into the arrays by the protocol above (``status`` first), and the staging
group is renamed away (one atomic rename: readers stop overlaying it) and
deleted. A staging group without ``status`` is an interrupted creation, which
:func:`recover` removes (no worker writes a group without it).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import time
import uuid
from pathlib import Path

import numpy as np

from lvuq.errors import StoreError
from lvuq.stophook import stop_point
from lvuq.sweep import store as st
from lvuq.sweep.shardfiles import INDEX_CODECS

__all__ = ["COMPACT_CHUNK", "COMPACT_SHARD", "compact_study", "count_files", "expand_study", "finish_compaction",
           "has_staging", "is_compacted", "recover"]

log = logging.getLogger(__name__)

#: samples per inner chunk and per shard (file) of a compacted per-sample array
COMPACT_CHUNK = 4096
COMPACT_SHARD = 65536
SCRATCH = st.SCRATCH
_V2_KEY = re.compile(r"^\d+(\.\d+)*$")


def _meta(path: Path) -> dict:
    return json.loads((path / "zarr.json").read_text())


def _compacted_meta(meta: dict) -> bool:
    return meta.get("chunk_key_encoding", {}).get("name") == "v2"


def count_files(path: str | Path) -> int:
    """Number of files under ``path`` (a store or a study group), the studies' leases left out."""
    from lvuq.sweep.lease import LEASE

    n = 0
    for _, dirs, files in os.walk(path):
        dirs[:] = [d for d in dirs if d != LEASE]
        n += len(files)
    return n


def _sample_arrays(gpath: Path) -> list[str]:
    """The study's per-sample arrays (dimension ``sample`` first), by name, from their ``zarr.json``."""
    names = []
    for entry in os.scandir(gpath):
        if not entry.is_dir():
            continue
        try:
            meta = _meta(Path(entry.path))
        except FileNotFoundError:
            continue
        if meta.get("node_type") == "array" and (meta.get("dimension_names") or [None])[0] == "sample":
            names.append(entry.name)
    return sorted(names)


def is_compacted(store_path: str | Path, study: str) -> bool:
    """Whether any per-sample array of the study is in the compacted layout."""
    gpath = Path(store_path) / study
    st.open_study(store_path, study)  # StoreError for a study that is not there
    return any(_compacted_meta(_meta(gpath / name)) for name in _sample_arrays(gpath))


def _clean(path: Path) -> None:
    """Delete the files of ``path`` (an array) that its current ``zarr.json`` does not describe."""
    compacted = _compacted_meta(_meta(path))
    for entry in path.iterdir():
        if entry.name == "zarr.json" or (compacted and _V2_KEY.match(entry.name)) or (
                not compacted and entry.name == "c"):
            continue
        log.debug("removing %s (not part of the array's current layout)", entry)
        shutil.rmtree(entry) if entry.is_dir() else entry.unlink()


def has_staging(store_path: str | Path, study: str) -> bool:
    """Whether the study has a (complete) staging group: compacted, with rows written since."""
    return (Path(store_path) / study / st.STAGING / "status" / "zarr.json").is_file()


def recover(store_path: str | Path, study: str) -> None:
    """Finish the clean-up of an interrupted compaction, expansion or staging change (driver only)."""
    gpath = Path(store_path) / study
    st.open_study(store_path, study)  # StoreError for a study that is not there
    _remove_partials(Path(store_path), gpath)
    for name in _sample_arrays(gpath):
        _clean(gpath / name)
    if (gpath / SCRATCH).exists():
        log.info("%s: removing the scratch copies of an interrupted compaction", gpath)
        shutil.rmtree(gpath / SCRATCH)
    for entry in gpath.glob(f"{st.STAGING}.merged-*"):  # merged staging groups not yet deleted
        shutil.rmtree(entry)
    staging = gpath / st.STAGING
    if staging.exists() and not has_staging(store_path, study):  # interrupted creation: no worker wrote it
        log.info("%s: removing an incomplete staging group", staging)
        shutil.rmtree(staging)
    elif staging.exists():
        for name in st.WORKER_ARRAYS:
            if (staging / name / "zarr.json").is_file():
                _clean(staging / name)


def _remove_partials(store_path: Path, gpath: Path) -> None:
    """Delete the temporary files (``*.partial``: Zarr's and lvuq's atomic writes) that killed
    processes left in the study (its lease aside, which its holder tidies) and, if older than
    the lease timeout (the writes of other studies' drivers take milliseconds), in the store's root."""
    from lvuq.sweep.lease import LEASE, TIMEOUT

    for top, dirs, files in os.walk(gpath):
        dirs[:] = [d for d in dirs if not (top == str(gpath) and d == LEASE)]
        for f in files:
            if f.endswith(".partial"):
                log.debug("removing %s/%s (left by an interrupted write)", top, f)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(os.path.join(top, f))
    now = time.time()
    for entry in os.scandir(store_path):
        if entry.is_file() and entry.name.endswith(".partial") and now - entry.stat().st_mtime > TIMEOUT:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(entry.path)


def _drop_staging(gpath: Path) -> None:
    """Remove the staging group: one atomic rename (readers then no longer overlay it), then delete."""
    if not (gpath / st.STAGING).exists():
        return
    gone = gpath / f"{st.STAGING}.merged-{uuid.uuid4().hex[:8]}"
    stop_point("compact.merged")
    os.rename(gpath / st.STAGING, gone)
    stop_point("compact.staging_dropped")
    shutil.rmtree(gone)


def _create_staging(g, gpath: Path, block: int) -> None:
    """An empty staging group (live layout, same shapes) for the rows still to run; ``status`` last."""
    sg = g.require_group(st.STAGING)
    for name in st.WORKER_ARRAYS:  # status is the last of them: its zarr.json marks the group complete
        if name not in g:
            continue
        arr = g[name]
        meta = _meta(gpath / name)
        dtype = str if meta["data_type"] == "string" else arr.dtype
        sg.create_array(name, shape=arr.shape, dtype=dtype, fill_value=arr.fill_value,
                        dimension_names=meta.get("dimension_names"), attributes=dict(arr.attrs), overwrite=True,
                        **_layout(name, tuple(arr.shape[1:]), False, block))
        stop_point("compact.staging_array")


def _layout(name: str, ndim_rest: tuple, compacted: bool, block: int) -> dict:
    if compacted:
        return {"chunks": (COMPACT_CHUNK,) + ndim_rest, "shards": (COMPACT_SHARD,) + ndim_rest,
                "chunk_key_encoding": {"name": "v2", "separator": "."}}
    driver = name in ("sample", "x") or st.SAMPLE_ARRAYS.get(name, ("", "", "worker"))[2] == "driver"
    shards = (block * -(-st.SHARD // block),) + ndim_rest if driver and block < st.SHARD else None
    return {"chunks": (block,) + ndim_rest, "shards": shards,
            "chunk_key_encoding": {"name": "default", "separator": "/"}}


def _layout_meta(meta: dict, layout: dict) -> dict:
    """The ``zarr.json`` of an array rewritten in ``layout`` (:func:`_layout`): ``meta`` with its chunk grid,
    chunk keys and codecs replaced, the chunks' own codecs kept - what Zarr's ``create_array`` with the
    same arguments writes (``tests/test_shardfiles.py`` compares them)."""
    codecs = meta["codecs"]
    inner = codecs[0]["configuration"]["codecs"] if codecs and codecs[0]["name"] == "sharding_indexed" else codecs
    encoding = layout["chunk_key_encoding"]
    out = dict(meta)
    out["chunk_grid"] = {"name": "regular",
                         "configuration": {"chunk_shape": list(layout["shards"] or layout["chunks"])}}
    out["chunk_key_encoding"] = {"name": encoding["name"], "configuration": {"separator": encoding["separator"]}}
    out["codecs"] = inner if not layout["shards"] else [{"name": "sharding_indexed", "configuration": {
        "chunk_shape": list(layout["chunks"]), "codecs": inner,
        "index_codecs": INDEX_CODECS, "index_location": "end"}}]
    return out


def _relayout(g, gpath: Path, name: str, compacted: bool, block: int, data=None) -> bool:
    """Rewrite one array in the compacted (or live) layout by the protocol above, with ``data``
    (default: its own); False if it already is in that layout and no ``data`` is given. Its new
    ``zarr.json`` and data files are written here (:func:`_layout_meta`, :func:`lvuq.sweep.store.direct_files`),
    through Zarr only for a layout those do not cover."""
    dst = gpath / name
    meta = _meta(dst)
    if _compacted_meta(meta) == compacted and data is None:
        return False
    if data is None:
        direct = st.direct_files(dst)
        data = direct[:] if direct is not None else g[name][...]
    src = gpath / SCRATCH / name
    if src.exists():  # an interrupted attempt's copy
        shutil.rmtree(src)
    src.mkdir(parents=True)
    layout = _layout(name, tuple(meta["shape"][1:]), compacted, block)
    (src / "zarr.json").write_text(json.dumps(_layout_meta(meta, layout), indent=2))
    if meta["shape"][0]:
        direct = st.direct_files(src)
        if direct is not None:
            direct.write_all(data)
        else:
            import zarr

            zarr.open_array(src, mode="r+", zarr_format=3)[...] = data
    stop_point("compact.scratch")
    _clean(dst)  # strays of an interrupted attempt
    for entry in src.iterdir():
        if entry.name != "zarr.json":
            os.rename(entry, dst / entry.name)
    stop_point("compact.renamed")
    os.replace(src / "zarr.json", dst / "zarr.json")  # the switch
    stop_point("compact.switched")
    _clean(dst)
    shutil.rmtree(src)
    return True


def _rewrite(store_path: str | Path, study: str, compacted: bool, keep_live: bool = False) -> dict:
    from lvuq.sweep.lease import study_lease

    with study_lease(store_path, study):
        return _rewrite_held(Path(store_path), study, compacted, keep_live)


def _rewrite_held(store_path: Path, study: str, compacted: bool, keep_live: bool) -> dict:
    gpath = store_path / study
    recover(store_path, study)
    g = st.open_study(store_path, study, "r+")
    block = st.block_of(g)
    staged = has_staging(store_path, study)
    merged = (st.read_arrays(store_path, study, [n for n in st.WORKER_ARRAYS if n in g], whole=True)
              if staged else {})
    names = [n for n in _sample_arrays(gpath) if _compacted_meta(_meta(gpath / n)) != compacted or n in merged]
    live = keep_live and compacted  # rows still to run: a fresh staging group for them
    out = {"study": study, "layout": "compacted" if compacted else "live", "arrays": names,
           "merged_staging": staged, "files_before": count_files(gpath)}
    t0 = time.perf_counter()
    if names or staged or (live and not has_staging(store_path, study)):
        g.require_group(SCRATCH)  # first: marks the rewrite for other studies' drivers (st.consolidate)
        st.drop_consolidated(store_path)
        for name in sorted(names, key=lambda n: n != "status"):  # status first: see "Per-role compaction"
            _relayout(g, gpath, name, compacted, block, merged.get(name))
        if (gpath / SCRATCH).exists():
            shutil.rmtree(gpath / SCRATCH)
        _drop_staging(gpath)  # every staged row is in the arrays now
        if live:
            _create_staging(g, gpath, block)
        g.attrs["layout"] = out["layout"]
        st.consolidate(store_path, study)
    out.update(files_after=count_files(gpath), seconds=time.perf_counter() - t0)
    return out


def compact_study(store_path: str | Path, study: str, force: bool = False, keep_live: bool = False) -> dict:
    """Merge the per-sample chunks of a study into shards (driver only; idempotent, crash-safe).

    Rows staged since an earlier compaction are merged too. With
    ``keep_live`` (per-role compaction: the driver's run goes on with other
    roles, no task in flight) a fresh staging group is created for the rows
    still to run. Refused (StoreError) while samples are recorded as running -
    a run may be writing them - unless ``force``. Returns ``{"study",
    "layout", "arrays" (rewritten), "merged_staging", "files_before",
    "files_after", "seconds"}``.
    """
    status = st.read_status(store_path, study)
    n_running = int(np.sum(status == st.RUNNING))
    if n_running and not force:
        raise StoreError(f"{store_path}/{study}: {n_running} samples are recorded as running (a run may be "
                         "writing them); finish them with `lvuq run` first, or pass --force if no run is active")
    out = _rewrite(store_path, study, True, keep_live)
    log.info("%s/%s: compacted %d arrays, %d -> %d files in %.2f s", store_path, study, len(out["arrays"]),
             out["files_before"], out["files_after"], out["seconds"])
    return out


def finish_compaction(store_path: str | Path, study: str) -> dict | None:
    """Compact a study that has no rows to run but is not wholly compacted (a compaction or merge
    interrupted by a killed driver, or files it left); the result of :func:`compact_study`, or None
    if there is nothing to finish (driver only: ``lvuq run`` of a finished study calls it)."""
    gpath = Path(store_path) / study
    status = st.read_status(store_path, study)
    if np.any((status == st.PENDING) | (status == st.RUNNING)):
        return None
    st.open_study(store_path, study)
    leftovers = (gpath / SCRATCH).exists() or (gpath / st.STAGING).exists() or any(
        gpath.glob(f"{st.STAGING}.merged-*"))
    if not leftovers and all(_compacted_meta(_meta(gpath / name)) for name in _sample_arrays(gpath)):
        return None
    log.info("%s/%s: finishing an interrupted compaction", store_path, study)
    return compact_study(store_path, study)


def expand_study(store_path: str | Path, study: str) -> dict:
    """Back to the live layout (one chunk file per block), staged rows merged (driver only)."""
    out = _rewrite(store_path, study, False)
    if out["arrays"]:
        log.info("%s/%s: expanded %d compacted arrays to the live layout in %.2f s", store_path, study,
                 len(out["arrays"]), out["seconds"])
    return out
