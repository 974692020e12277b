"""The Zarr v3 store of studies (format 2, see docs/store.md).

This module holds the store's vocabulary (status codes, per-sample arrays),
opening and bulk reading, and the worker-side writes; creating and extending
a study group is :mod:`lvuq.sweep.prepare`, compaction
:mod:`lvuq.sweep.compact`, run records :mod:`lvuq.sweep.provenance`, the KL
basis and surrogates :mod:`lvuq.sweep.attachments`.

Worker-written arrays are chunked in *blocks* of ``block`` samples (1 for the
LV model; see :func:`lvuq.sweep.prepare.block_size`). A task owns whole
blocks, so two tasks never write the same chunk file: :func:`write_rows`
writes a contiguous range of whole blocks with one write per array, data
first and ``status`` last, through :class:`ChunkFiles` (the chunk files
encoded here, as Zarr would, without its event loop). A compacted study that
still has rows to run has a staging group (:data:`STAGING`) that workers
write and readers overlay (:class:`Overlay`, :func:`overlay`). Format-1
stores (one chunk per sample, no provenance arrays) are blocks of one and
read the same way.
"""

from __future__ import annotations

import functools
import logging
import os
import time
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lvuq.errors import StoreError, did_you_mean
from lvuq.sweep.chunkfiles import TEMPORARY_FOLDER, ChunkFiles

__all__ = [
    "ChunkFiles",
    "SAMPLE_ARRAYS",
    "SHARD",
    "STAGING",
    "WORKER_ARRAYS",
    "consolidate",
    "direct_files",
    "drop_consolidated",
    "FORMAT",
    "READABLE_FORMATS",
    "STATUS",
    "PENDING",
    "RUNNING",
    "OK",
    "FAILED",
    "block_of",
    "open_store",
    "list_studies",
    "open_study",
    "read_attrs",
    "read_arrays",
    "read_status",
    "mark_running",
    "worker_arrays",
    "read_rows",
    "write_rows",
    "write_sample_result",
]

log = logging.getLogger(__name__)

#: The kept scratch folders of a command model (``<study>/workdirs``, plain folders beside the study's
#: arrays) are no Zarr nodes; Zarr's warning about them on every listing of the study group says nothing.
WORKDIRS = "workdirs"
warnings.filterwarnings("ignore", message=f"Object at {WORKDIRS} is not recognized", category=UserWarning)
#: Zarr's note that consolidated metadata is not part of the v3 specification, on every consolidation
#: (:func:`consolidate`): known, and xarray relies on it. Ignored for the whole process, not only inside
#: ``consolidate``: ``warnings.catch_warnings`` is not thread-safe, and a thread that enters or leaves it
#: meanwhile (an emulator's fit, say) let the note through there.
warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part", category=UserWarning)
#: The temporary files and folders of lvuq's own atomic writes (``.<name>.<unique>.partial``, a lease's
#: ``tmp-<token>``: :mod:`lvuq.sweep.lease`) that a consolidation's walk may catch for a moment, as Zarr's
#: warning names them. Ignored for the whole process, as the note above; other unknown objects still show.
TEMPORARY_OBJECTS = rf"Object at (\S*/)?(\.[^/\s]+\.partial|{TEMPORARY_FOLDER}) is not recognized"
warnings.filterwarnings("ignore", message=TEMPORARY_OBJECTS, category=UserWarning)

FORMAT = 2
#: formats this lvuq reads (format 1: one chunk per sample, no provenance arrays; upgraded in place by a run)
READABLE_FORMATS = (1, 2)
STATUS = ("pending", "running", "ok", "failed")
PENDING, RUNNING, OK, FAILED = range(4)
#: per-sample arrays: name -> (dtype, fill value, written by); ``status`` last (written last)
SAMPLE_ARRAYS = {
    "role": ("int8", 0, "driver"),
    "role_index": ("int64", -1, "driver"),
    "y": ("float64", np.nan, "worker"),
    "error": (str, "", "worker"),
    "wall_time": ("float64", np.nan, "worker"),
    "newton_iterations": ("int32", -1, "worker"),
    "attempts": ("int8", 0, "worker"),
    "run": ("int32", -1, "worker"),
    "worker": (str, "", "worker"),
    "finished_at": ("float64", np.nan, "worker"),
    "status": ("int8", PENDING, "worker"),
}
WORKER_ARRAYS = tuple(k for k, v in SAMPLE_ARRAYS.items() if v[2] == "worker")
#: Samples per shard of the driver-written per-sample arrays (``sample``, ``x``, ``role``,
#: ``role_index``) of studies with blocks smaller than this: one file per shard, which makes
#: creating and reading large designs 2-3x faster. Workers never write these arrays.
SHARD = 1024
#: Subgroup of a compacted study holding, in the live layout, the rows workers wrote since the
#: compaction (a role compacted while other roles run); readers overlay it, the driver merges it.
STAGING = "_live"
#: Subgroup of a study holding the scratch copies of a compaction or expansion while it runs.
SCRATCH = "_compacting"
#: arrays added by format 2 (absent from format-1 stores; read as their fill values)
PROVENANCE_ARRAYS = ("run", "worker")
DEFAULT_READ = ("x", "y", "role", "role_index", "status", "error", "wall_time", "newton_iterations",
                "attempts", "finished_at")


def open_store(store_path: str | Path, mode: str = "r"):
    """The root group of a store; StoreError if it is missing (mode "r"/"r+") or not a Zarr store."""
    import zarr
    from zarr.storage import LocalStore

    path = Path(store_path)
    if mode in ("r", "r+") and not (path / "zarr.json").is_file():
        raise StoreError(f"{path}: not a lvuq store (no zarr.json); run `lvuq run STUDY.toml --store {path}` first")
    from zarr.errors import ContainsGroupError

    try:
        # never trust consolidated metadata here: it is a read-only convenience for xarray
        try:
            return zarr.open_group(store=LocalStore(path, read_only=(mode == "r")), mode=mode, zarr_format=3,
                                   use_consolidated=False)
        except ContainsGroupError:
            if mode != "a":
                raise
            # another process created the store between zarr's look and its write (two drivers at once): open it
            return zarr.open_group(store=LocalStore(path), mode="r+", zarr_format=3, use_consolidated=False)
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
    g = root[study]
    fmt = g.attrs.get("lvuq_format")
    if fmt not in READABLE_FORMATS:
        raise StoreError(f"{store_path}/{study}: store format {fmt!r}; this lvuq reads formats "
                         f"{', '.join(map(str, READABLE_FORMATS))} - use the lvuq version that wrote it")
    return g


def update_attrs(node, attrs: Mapping) -> None:
    """Add ``attrs`` to the attributes of a group (or array) ``node`` in one write of its metadata.

    zarr's ``node.attrs.update(d)`` writes the metadata once per key: slower, and
    a process killed in between leaves some of the keys written and others not.
    """
    node.update_attributes(dict(attrs))


def read_attrs(store_path: str | Path, study: str) -> dict:
    """The attributes of a study group as a plain dict."""
    return dict(open_study(store_path, study).attrs)


def read_status(store_path: str | Path, study: str) -> np.ndarray:
    """Status codes of all samples, shape (n_samples,) int8."""
    return read_arrays(store_path, study, ["status"])["status"]


def block_of(g) -> int:
    """Samples per chunk of the worker-written arrays of a live study group (1 for format 1)."""
    return int(g.attrs.get("block", 1))


def _stamp(path: Path) -> tuple:
    try:
        s = os.stat(path / "zarr.json")
        return s.st_ino, s.st_mtime_ns
    except FileNotFoundError:
        return None


#: Attempts of :func:`read_arrays` at a consistent read before it says the study is being rewritten.
READ_ATTEMPTS = 20


def read_arrays(store_path: str | Path, study: str, names: Sequence[str] | None = None,
                whole: bool = False) -> dict[str, np.ndarray]:
    """The named arrays of a study (default: the common ones) as numpy arrays, plus ``input``/``qoi`` names.

    Each array is read whole, in one call, whatever its layout (live blocks or
    compacted shards). Provenance arrays missing from a format-1 store come
    back as their fill values. Rows staged since a compaction
    (:data:`STAGING`) replace the compacted ones (:func:`overlay`).

    The result is a consistent snapshot while a driver and its workers write
    the study: ``status`` is read before the other arrays and again after them
    (workers write data first, status last), and a row whose status changed in
    between comes back as running, without data (as it was at some moment of
    the read), and so does any row not done (pending or running): its data may
    be written already while its status is not (unless ``whole``); an array
    whose layout a compaction switched while it was read
    is read again; rows of an extension whose counts are not yet written are
    left out (unless ``whole``: every row of the arrays, for the driver's
    compaction). Raises StoreError (one line) when no consistent read succeeds
    in :data:`READ_ATTEMPTS` attempts (a compaction rewriting the study).
    """
    g = open_study(store_path, study)
    gpath = Path(store_path) / study
    names = list(dict.fromkeys(names or DEFAULT_READ))
    unknown = [n for n in names if n not in SAMPLE_ARRAYS and n not in ("x", "sample")]
    if unknown:
        raise StoreError(f"{store_path}/{study}: no per-sample array {unknown[0]!r}; "
                         f"{did_you_mean(unknown[0], ['x', 'sample', *SAMPLE_ARRAYS])}")
    for attempt in range(READ_ATTEMPTS):
        try:
            n = None if whole else g.attrs.get("n_samples")
            out = _snapshot(g, gpath, names, None if n is None else int(n), undone_empty=not whole)
        except (FileNotFoundError, KeyError, ValueError) as exc:  # a folder renamed or deleted under the read
            log.debug("%s/%s: read interrupted by a rewrite (%s); reading again", store_path, study, exc)
            out = None
        if out is not None:
            break
        time.sleep(0.002 * (attempt + 1))
        g = open_study(store_path, study)
    else:
        raise StoreError(f"{store_path}/{study}: the study is being compacted or extended by its driver; "
                         "read it again in a moment")
    out["input"] = [str(s) for s in g["input"][:]]
    out["qoi"] = [str(s) for s in g["qoi"][:]]
    return out


def _snapshot(g, gpath: Path, names: list[str], n_samples: int | None, undone_empty: bool = True) -> dict | None:
    """One attempt of :func:`read_arrays`; None if a concurrent rewrite spoilt it (``undone_empty``: rows not
    done come back without data)."""
    watch = len(names) > 1 or names != ["status"]  # a status alone is consistent per row
    order = ["status"] + [k for k in names if k != "status"] if watch else names
    before = _stamp(gpath / STAGING / "status")  # the staging group read first, the compacted arrays after
    wanted = ({"status", *names} if watch else {"status"}) & set(WORKER_ARRAYS)
    staged = _read(g[STAGING], gpath / STAGING, [k for k in order if k in wanted]) if before else {}
    out = _read(g, gpath, order)
    if _stamp(gpath / STAGING / "status") != before:
        log.debug("%s: staging group merged while reading; reading again", gpath)
        return None
    if staged:
        overlay(staged, out)
    if watch:
        status = out["status"]
        again = _read(g[STAGING], gpath / STAGING, ["status"]) if before else {}
        last = _read(g, gpath, ["status"])
        if again:
            overlay(again, last)
        if _stamp(gpath / STAGING / "status") != before or last["status"].shape != status.shape:
            return None
        changed = np.flatnonzero(last["status"] != status)
        if changed.size:  # written while we read: running, no data yet
            out["status"] = np.array(status)
            out["status"][changed] = RUNNING
        # a worker writes a row's data before its status: none of a row's data counts before it is done
        empty = np.flatnonzero(out["status"] <= RUNNING) if undone_empty else changed
        if empty.size:
            for k in (set(out) & set(WORKER_ARRAYS)) - {"status"}:
                dtype, fill, _ = SAMPLE_ARRAYS[k]
                out[k] = np.array(out[k])
                out[k][empty] = fill
    lengths = {k: v.shape[0] for k, v in out.items() if k in SAMPLE_ARRAYS or k in ("x", "sample", "y")}
    if len(set(lengths.values())) > 1 and n_samples is None:
        return None  # an extension resizing the arrays
    if n_samples is not None:
        if min(lengths.values(), default=n_samples) < n_samples:
            return None
        out = {k: v[:n_samples] if k in lengths else v for k, v in out.items()}
    if "status" not in names:
        out.pop("status", None)
    return out


def _read(g, gpath: Path, names) -> dict[str, np.ndarray]:
    import zarr

    n = int(g["status"].shape[0])
    out = {}
    with zarr.config.set({"async.concurrency": 64, "codec_pipeline.batch_size": 256}):
        for k in names:
            if k not in g and k in SAMPLE_ARRAYS:
                dtype, fill, _ = SAMPLE_ARRAYS[k]
                out[k] = np.full(n, fill, dtype=object if dtype is str else dtype)
                continue
            for _ in range(5):
                before = _stamp(gpath / k)
                direct = direct_files(gpath / k)  # live blocks or shards: read the files here, ~10x faster
                data = direct[:] if direct is not None else np.asarray(g[k][...])
                if _stamp(gpath / k) == before:
                    break
                log.debug("%s/%s: layout switched while reading; reading again", gpath, k)
            out[k] = data
    return out


def direct_files(path: Path):
    """The direct reads of the array at ``path``: :class:`ChunkFiles` (live chunk files) or
    :class:`lvuq.sweep.shardfiles.ShardFiles` (shards); None for any other layout (read through Zarr)."""
    import json

    from lvuq.sweep.shardfiles import ShardFiles

    meta = json.loads((path / "zarr.json").read_text())  # read once for both
    return ChunkFiles.of(path, meta) or ShardFiles.of(path, meta)


def _rewriting(store_path: Path, study: str) -> bool:
    """Whether a study other than ``study`` is being compacted or expanded (its scratch group exists)."""
    try:
        return any(e.is_dir() and e.name != study and os.path.isdir(os.path.join(e.path, SCRATCH))
                   for e in os.scandir(store_path))
    except FileNotFoundError:
        return False


def consolidate(store_path: str | Path, study: str) -> None:
    """Consolidate the store's metadata (driver only, after every metadata change of ``study``).

    Only ``xarray.open_zarr(store, group=study)`` reads it (from the root,
    fast and without a warning); lvuq itself always reads the arrays' own
    metadata, so stale consolidated metadata can never mislead a run.
    Workers change no metadata, so their writes never make it stale.
    While the driver of another study of the store rewrites its layout
    (:mod:`lvuq.sweep.compact`, which removes the consolidated metadata first
    and writes it again at its end), nothing is consolidated: the other
    study's metadata would be caught half switched.

    The nodes' ``zarr.json`` files are read by lvuq
    (:func:`lvuq.sweep.consolidation.update_study`): where the root holds
    consolidated metadata already, only those of ``study``, so the cost does
    not grow with the other studies of the store; else (a new store, after
    a compaction) all of them. Zarr's own walk, 10-30x slower, runs only
    where that declines (a ``zarr.json`` that does not parse, a root
    rewritten meanwhile by another process).
    """
    from lvuq.sweep.consolidation import update_study

    store_path = Path(store_path)
    if _rewriting(store_path, study):
        log.debug("%s: not consolidated, another study is being rewritten (it consolidates at its end)", store_path)
        return
    if update_study(store_path, study):
        log.debug("consolidated metadata of %s updated for %s", store_path, study)
    else:
        _consolidate_all(store_path, study)
    if _rewriting(store_path, study):  # one began meanwhile: our copy may hold its old layout
        drop_consolidated(store_path)


def _consolidate_all(store_path: Path, study: str) -> None:
    """Zarr's consolidation: a walk of every node of the store."""
    import zarr
    from zarr.storage import LocalStore

    log.debug("consolidating the metadata of %s after changes to %s", store_path, study)
    with warnings.catch_warnings():  # "not part of the Zarr v3 spec": known, xarray relies on it
        # also here, beside the process-wide filter above: pytest resets the filters for each test (and a
        # caller may call warnings.resetwarnings), which drops the one set at import
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        # the temporary file of a lease heartbeat (an atomic write) caught in the walk
        warnings.filterwarnings("ignore", message=TEMPORARY_OBJECTS, category=UserWarning)
        zarr.consolidate_metadata(LocalStore(store_path), zarr_format=3)


def drop_consolidated(store_path: str | Path) -> None:
    """Remove the root's consolidated metadata (atomic rewrite of the root zarr.json; driver only)."""
    import json

    from lvuq.sweep.consolidation import rewrite_root

    store_path = Path(store_path)
    doc = json.loads((store_path / "zarr.json").read_text())
    if doc.pop("consolidated_metadata", None) is not None:
        rewrite_root(store_path, doc)


# -------------------------------------------------------------- worker side
class Overlay:
    """A worker-written array of a compacted study together with its staging copy (:data:`STAGING`).

    Reading row ``i`` gives the staged value when the staged ``status`` of
    ``i`` is not pending (a task wrote it since the compaction), else the
    compacted one; writing goes to the staging copy (live layout, one file per
    block), so workers never touch the compacted shards.
    """

    def __init__(self, staged, compacted, staged_status):
        self.staged, self.compacted, self.staged_status = staged, compacted, staged_status
        self.shape = compacted.shape

    def __getitem__(self, sel: slice) -> np.ndarray:
        mask = np.asarray(self.staged_status[sel]) != PENDING
        out = np.array(self.compacted[sel])
        if mask.any():
            out[mask] = np.asarray(self.staged[sel])[mask]
        return out

    def __setitem__(self, sel: slice, values) -> None:
        self.staged[sel] = values


def overlay(staged: Mapping[str, np.ndarray], arrays: dict) -> dict:
    """``arrays`` (whole compacted arrays) with the rows of ``staged`` (whole staged arrays,
    ``status`` among them) whose staged status is not pending; in place, returned."""
    mask = np.asarray(staged["status"]) != PENDING
    if mask.any():
        for k, v in staged.items():
            if k in arrays:
                arrays[k] = np.array(arrays[k])
                arrays[k][mask] = np.asarray(v)[mask]
    return arrays


def _open_direct(g, gpath: Path, names) -> dict:
    return {name: ChunkFiles.of(gpath / name) or g[name] for name in names if name in g}


@functools.lru_cache(maxsize=32)
def _worker_arrays(store_path: str, study_name: str, n_samples: int, stamp: tuple,
                   staged_stamp: tuple | None = None) -> tuple[dict, int, bool]:
    import zarr
    from zarr.storage import LocalStore

    if not (Path(store_path) / study_name / "zarr.json").is_file():  # (a LocalStore would create its folder)
        raise StoreError(f"{store_path}/{study_name}: no such study (store deleted or moved?)")
    store = LocalStore(store_path)
    g = zarr.open_group(store=store, path=study_name, mode="r+", use_consolidated=False)
    out = {name: g[name] for name in WORKER_ARRAYS if name in g}
    if out["status"].shape[0] != n_samples:
        raise StoreError(f"{store_path}/{study_name}: has {out['status'].shape[0]} samples, "
                         f"the task expected {n_samples}")
    block = block_of(g)
    live = all(arr.chunks[0] == block and arr.shards is None for arr in out.values())
    gpath = Path(store_path) / study_name
    if live:  # direct chunk-file I/O where the layout allows it (all of lvuq's live arrays)
        out = _open_direct(g, gpath, out)
    elif staged_stamp is not None:  # compacted, with a staging group for the rows still to run
        staged = _open_direct(g[STAGING], gpath / STAGING, out)
        if set(staged) != set(out) or staged["status"].shape[0] != n_samples:
            raise StoreError(f"{gpath}/{STAGING}: incomplete staging group; run `lvuq compact` to repair it")
        out = {name: Overlay(staged[name], arr, staged["status"]) for name, arr in out.items()}
        live = True
    return out, block, live


def worker_arrays(store_path: str | Path, study_name: str, n_samples: int, writing: bool = True) -> tuple[dict, int]:
    """``({name: zarr array}, block)`` of the worker-written arrays (cached per process).

    The cache is keyed by the identity of ``status/zarr.json`` (and of the
    staging group's), which every resize, layout switch or staging change by
    the driver replaces, so a long-lived worker never uses stale metadata. In
    the live layout the arrays are the study's own (:class:`ChunkFiles`); in a
    compacted study with a staging group they are :class:`Overlay` views that
    write the staging copy. With ``writing``, StoreError for a compacted study
    without staging group (only the driver writes it).
    """
    gpath = Path(store_path) / study_name
    stamp, staged = _stamp(gpath / "status"), _stamp(gpath / STAGING / "status")
    arrays, block, live = _worker_arrays(str(store_path), study_name, int(n_samples), stamp, staged)
    if writing and not live:
        raise StoreError(f"{store_path}/{study_name}: compacted (not in the live layout of blocks of {block}); "
                         "only the driver writes a compacted study, after expanding it (lvuq run does)")
    return arrays, block


def read_rows(arrays: Mapping, start: int, stop: int, names: Sequence[str] | None = None) -> dict:
    """Rows ``start:stop`` of the worker arrays (all, or ``names``), numpy arrays."""
    return {k: np.asarray(arrays[k][start:stop]) for k in (names or arrays)}


def write_rows(arrays: Mapping, start: int, stop: int, rows: Mapping[str, np.ndarray],
               block: int | None = None, study_dir: Path | None = None) -> None:
    """Write rows ``start:stop`` (whole blocks of the caller's task): data first, ``status`` last.

    One write per array (per block with :class:`ChunkFiles`: one file each, a
    block that is all fill value - e.g. ``error`` of samples that did not fail -
    costs one ``unlink`` of a file that is not there); arrays absent from a
    format-1 store are skipped. ``block`` and ``study_dir`` are accepted for
    older callers and unused.
    """
    for k in WORKER_ARRAYS:
        if k in rows and k in arrays and k != "status":
            arrays[k][start:stop] = rows[k]
    if "status" in rows:
        arrays["status"][start:stop] = rows["status"]


def _single(store_path, study_name, i, n_samples):
    arrays, block = worker_arrays(store_path, study_name, n_samples)
    lo = (i // block) * block
    hi = min(lo + block, n_samples)
    return arrays, lo, hi, read_rows(arrays, lo, hi)


def sample_status(store_path: str | Path, study_name: str, i: int, n_samples: int) -> int:
    """Status code of one sample (worker side)."""
    return int(worker_arrays(store_path, study_name, n_samples, writing=False)[0]["status"][i])


def mark_running(store_path: str | Path, study_name: str, i: int, n_samples: int) -> None:
    """Set sample i to "running" (worker side; the caller owns the sample's block)."""
    arrays, lo, hi, rows = _single(store_path, study_name, i, n_samples)
    rows["status"][i - lo] = RUNNING
    arrays["status"][lo:hi] = rows["status"]


def write_sample_result(store_path: str | Path, study_name: str, i: int, n_samples: int, *,
                        y: Sequence[float], ok: bool, error: str = "", wall_time: float = float("nan"),
                        newton_iterations: int = -1, attempts: int = 1, **provenance) -> None:
    """Write the result of sample i (worker side; the caller owns the sample's block), status last.

    ``provenance``: ``run``, ``worker``, ``finished_at`` (default: now).
    """
    import time

    arrays, lo, hi, rows = _single(store_path, study_name, i, n_samples)
    j = i - lo
    values = dict(y=np.asarray(y, dtype=float), error=str(error), wall_time=float(wall_time),
                  newton_iterations=int(newton_iterations), attempts=int(attempts),
                  finished_at=time.time(), status=OK if ok else FAILED, **provenance)
    for k, v in values.items():
        if k in rows:
            rows[k][j] = v
    write_rows(arrays, lo, hi, rows)
