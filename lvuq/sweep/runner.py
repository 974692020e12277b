"""Running the samples of a study on a Dask cluster.

:func:`run_samples` submits the samples that the store does not record as
done in batches (tasks of about a second of work, measured from the first
ones, or ``[design] batch``; one sample per task for LV solves), cut at the
store's block boundaries, with deterministic keys
``lvuq-<study>-<spec_hash[:8]>-<store hash>-<start>-<stop>``. Workers write
their own blocks (data first, status last); only the driver writes metadata.
The store is the record: a sample left "running" by an interrupted run is
submitted again, a sample already "ok" is never recomputed (the task itself
checks first). A failed solve is retried once with careful load stepping
inside the task, then recorded as failed with its reason. A worker that dies
is an infrastructure loss: Dask reruns its tasks on other workers, and a task
that keeps killing workers (``KilledWorker``) stays not done (running or
pending; the next run submits it again), never recorded as a model failure.
Study files, analysis and reports are composed around this by
:mod:`lvuq.workflow.run`.
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from lvuq.stophook import stop_point
from lvuq.sweep import store as st
from lvuq.sweep.models import run_batch
from lvuq.sweep.samples import ROLES

__all__ = ["Progress", "ROLE_COMPACT_BLOCKS", "TARGET_TASK_SECONDS", "batch_size", "cluster_client", "key_samples",
           "n_workers", "near_first", "run_samples", "task_key", "todo_samples"]

log = logging.getLogger(__name__)


def task_key(study, spec_hash: str, i: int, store: str | Path = "", stop: int | None = None,
             samples=None) -> str:
    """Deterministic Dask key of the batch of samples ``i..stop-1`` (or sample ``i``):
    ``lvuq-<study>-<spec_hash[:8]>-<store hash[:6]>-<i>[-<stop>]``; a batch of ``samples`` that
    are not consecutive (in the order of :func:`near_first`) ends ``-<i>_<j>_<k>...``.

    Two drivers of the same study and store on one scheduler share tasks (of equal
    batches); the store's path is in the key so that the same study run into two
    stores does not.
    """
    import hashlib

    sh = hashlib.sha1(str(store).encode()).hexdigest()[:6]
    if samples is not None and len(samples) > 1 and np.any(np.diff(np.asarray(samples)) != 1):
        return f"lvuq-{study.name}-{spec_hash[:8]}-{sh}-" + "_".join(str(int(k)) for k in samples)
    tail = f"{i}" if stop is None else f"{i}-{stop}"
    return f"lvuq-{study.name}-{spec_hash[:8]}-{sh}-{tail}"


def key_samples(key: str) -> list[int] | range:
    """The samples of a batch key of :func:`task_key` (``range(start, stop)`` or the listed ones).

    >>> key_samples("lvuq-a-b-c-3-5"), key_samples("lvuq-a-b-c-7_2_9")
    (range(3, 5), [7, 2, 9])
    """
    parts = key.rsplit("-", 2)
    if "_" in parts[-1]:
        return [int(k) for k in parts[-1].split("_")]
    return range(int(parts[-2]), int(parts[-1]))


#: At most this many samples are put in a nearest-neighbour order (quadratic work); more keep theirs.
NEAR_FIRST_MAX = 20_000


def near_first(todo: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The samples ``todo`` in the order of a nearest-neighbour chain through their inputs ``x[todo]``.

    Each next sample is the nearest not yet taken (inputs scaled by their
    standard deviation over ``todo``), starting from the one nearest to the
    coordinate-wise median. Workers that take the samples in this order get
    neighbours one after the other (warm starts and kept factors of the
    linear solver fit better). ``todo`` unchanged beyond :data:`NEAR_FIRST_MAX`.

    >>> near_first(np.arange(5), np.array([[0.0], [3.0], [1.0], [2.1], [4.0]])).tolist()
    [3, 1, 4, 2, 0]
    """
    todo = np.asarray(todo, dtype=np.int64)
    if todo.size < 3 or todo.size > NEAR_FIRST_MAX:
        return todo
    z = np.asarray(x, dtype=float)[todo].reshape(todo.size, -1)
    scale = z.std(axis=0)
    scale[~(scale > 0)] = 1.0
    z = z / scale
    left = np.ones(todo.size, dtype=bool)
    k = int(np.argmin(((z - np.median(z, axis=0)) ** 2).sum(axis=1)))
    order = []
    for _ in range(todo.size):
        order.append(k)
        left[k] = False
        if not left.any():
            break
        d = ((z - z[k]) ** 2).sum(axis=1)
        d[~left] = np.inf
        k = int(np.argmin(d))
    return todo[np.asarray(order)]


def todo_samples(status: np.ndarray, retry_failed: bool = False) -> np.ndarray:
    """Indices of the samples to submit: not ok (and not failed unless ``retry_failed``)."""
    not_done = status != st.OK
    if not retry_failed:
        not_done &= status != st.FAILED
    return np.flatnonzero(not_done)


@contextlib.contextmanager
def cluster_client(client=None, pending=None, **connect_options):
    """A client of the cluster the study runs on (:func:`lvuq.sweep.clusters.connect`), closed after.

    A given ``client`` (shared by the studies of a collection) is used as it is and left open;
    a ``pending`` cluster (:func:`lvuq.sweep.clusters.connect_soon`) is waited for and closed after;
    ``connect_options`` are those of :func:`~lvuq.sweep.clusters.connect` (options set to None
    are left at its defaults).
    """
    from lvuq.sweep.clusters import connect

    if client is not None:
        yield client
        return
    if pending is not None:
        handle = pending.handle()
    else:
        handle = connect(**{k: v for k, v in connect_options.items() if v is not None})
    try:
        yield handle.client
    finally:
        handle.close()


class Progress:
    """Counts of finished tasks and a progress line at most every ``every`` seconds."""

    def __init__(self, total: int, report: Callable[[str], None], every: float = 5.0):
        self.total, self.report, self.every = total, report, every
        self.ok = self.failed = self.skipped = self.lost = 0
        self.t0 = self.last = time.monotonic()
        self.last_line = ""

    def line(self) -> str:
        done = self.ok + self.failed + self.skipped
        rem = self.total - done - self.lost
        dt = time.monotonic() - self.t0
        rate = (self.ok + self.failed) / dt if dt > 0 else 0.0
        eta = f"{rem / rate:.0f} s" if rate > 0 else "?"
        return (f"{done}/{self.total} done ({self.ok} ok, {self.failed} failed, {self.skipped} already done), "
                f"{rem} remaining, {self.lost} lost, {rate:.2f} samples/s, ETA {eta}")

    def due(self) -> bool:
        """Whether a progress line is due (``every`` seconds since the last one)."""
        return time.monotonic() - self.last >= self.every

    def update(self, force: bool = False) -> None:
        now = time.monotonic()
        line = self.line()
        if (force or now - self.last >= self.every) and line != self.last_line:
            self.last, self.last_line = now, line
            self.report(line)


#: Target duration of one task (s): long enough that Dask's ~5-10 ms per task is < 1%,
#: short enough that a lost worker loses little and the progress line moves.
TARGET_TASK_SECONDS = 1.0
#: At least this many tasks per worker over the remaining samples (load balance).
TASKS_PER_WORKER = 4


def batch_size(cost: float, remaining: int, workers: int, block: int) -> int:
    """Samples per task for a measured ``cost`` (s per sample, task time included).

    ``TARGET_TASK_SECONDS / cost``, at most ``remaining / (TASKS_PER_WORKER *
    workers)``, at least one block, rounded up to whole blocks.

    >>> batch_size(1.2, 500, 2, 1)     # an LV solve: one sample per task
    1
    >>> batch_size(2e-5, 100000, 2, 1024)   # Ishigami: balance-limited, 13 blocks
    13312
    """
    b = 1.0 / max(cost, 1e-9) * TARGET_TASK_SECONDS
    b = min(b, remaining / (TASKS_PER_WORKER * max(workers, 1)))
    return int(max(1, -(-int(max(b, 1)) // block))) * block


def _batches(todo: np.ndarray, block: int, size: int) -> list[np.ndarray]:
    """Split ``todo`` (sorted; in any order with blocks of one sample) into batches of about ``size`` samples,
    cut only at block boundaries."""
    if not todo.size:
        return []
    blocks = todo // block
    cuts = np.flatnonzero(np.diff(blocks)) + 1  # first sample of each new block
    starts = np.concatenate([[0], cuts])
    out, lo = [], 0
    for s in starts[1:]:
        if s - lo >= size:
            out.append(todo[lo:s])
            lo = s
    out.append(todo[lo:])
    return out


def _tail_split(batches: list[np.ndarray], block: int, workers: int) -> list[np.ndarray]:
    """The last ``workers`` batches cut into one block each, so that the workers finish together (the
    last tasks are the smallest) instead of one waiting out another's last batch.

    >>> [b.tolist() for b in _tail_split([np.arange(0, 4), np.arange(4, 8), np.arange(8, 12)], 1, 2)]
    [[0, 1, 2, 3], [4], [5], [6], [7], [8], [9], [10], [11]]
    """
    head, tail = batches[:-workers], batches[-workers:]
    out = list(head)
    for b in tail:
        out += _batches(b, block, 1)
    return out


def n_workers(client) -> int:
    """The workers of the client's cluster now (at least 1)."""
    try:
        return max(1, len(client.scheduler_info(n_workers=-1)["workers"]))
    except Exception:  # noqa: BLE001
        return 1


def _gather(client, futures: list) -> dict:
    """``{key: result}`` of finished futures, in one round trip (one by one if that fails)."""
    if not futures:
        return {}
    try:
        return dict(zip((f.key for f in futures), client.gather(futures)))
    except Exception:  # noqa: BLE001 - e.g. a result lost with its worker: each on its own
        out = {}
        for f in futures:
            with contextlib.suppress(Exception):
                out[f.key] = f.result()
        return out


def _store_failure(exc) -> str | None:
    """Why the store cannot be written, if a task's exception says so (full, read-only, deleted)."""
    import errno

    from lvuq.errors import StoreError

    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES,
                                                  errno.ENOENT):
        return exc.strerror or str(exc)
    return str(exc) if isinstance(exc, StoreError) else None


def _account(fut, res, samples, prog: Progress, summary: dict, killed) -> None:
    """Count the result ``res`` of the finished batch future ``fut`` (None if it raised)."""
    if not isinstance(res, dict):
        exc = fut.exception()
        prog.lost += len(samples)
        summary["lost"].extend(int(i) for i in samples)
        if _store_failure(exc):  # every later task would fail the same way: the run stops
            summary.setdefault("store_failure", _store_failure(exc))
        if isinstance(exc, killed):
            log.warning("batch task %s lost with its worker (%s); its %d samples are left not done, "
                        "not model failures", fut.key, exc, len(samples))
        else:  # an infrastructure error of one task (e.g. the store): not a model failure either
            log.warning("batch task %s raised %s: %s; left as recorded in the store", fut.key,
                        type(exc).__name__, exc)
        return
    if "store_error" in res:  # the task could not write the store: its samples are not done, the run stops
        prog.lost += len(samples)
        summary["lost"].extend(int(i) for i in samples)
        summary.setdefault("store_failure", res["store_error"])
        return
    prog.ok += res["ok"]
    prog.failed += len(res["failed"])
    prog.skipped += res["skipped"]
    summary["failed"].update({int(i): r for i, r in res["failed"].items()})


#: A role whose rows span at least this many blocks, run together with other roles, is run first
#: and compacted as soon as it is finished (per-role compaction); smaller roles wait for the study.
ROLE_COMPACT_BLOCKS = 1024


def _phases(todo: np.ndarray, roles: np.ndarray, block: int) -> list[tuple[int | None, np.ndarray]]:
    """``[(role code or None, rows)]``: the big roles of ``todo`` (>= ROLE_COMPACT_BLOCKS blocks of
    rows in the study), largest first, each alone, then the rest; one phase if that splits nothing."""
    todo_roles = roles[todo]
    present = np.unique(todo_roles)
    size = {int(r): int(np.sum(roles == r)) for r in present}
    big = sorted((r for r in size if size[r] >= ROLE_COMPACT_BLOCKS * block), key=lambda r: -size[r])
    if not big or len(present) < 2:
        return [(None, todo)]
    out = [(r, todo[todo_roles == r]) for r in big]
    rest = todo[~np.isin(todo_roles, big)]
    return out + ([(None, rest)] if rest.size else [])


def _run_phase(client, todo: np.ndarray, block: int, size: int | None, workers: int, submit, prog: Progress,
               summary: dict, on_idle: Callable[[], None] | None = None) -> int | None:
    """Run the samples ``todo`` to the end (no task left in flight); returns the batch size used.

    ``on_idle`` is called once, as soon as every batch is submitted and fewer are in flight than there
    are workers (a worker is idle until the end).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    if size:
        first, rest = _batches(todo, block, size), []
    else:
        probe = _batches(todo, block, 1)
        first, rest = probe[:workers], probe[workers:]
    futures = submit(first)
    stop_point("runner.submitted")
    members = {f.key: b for f, b in zip(futures, first)}
    live = {f.key: f for f in futures}
    ac = as_completed(futures)
    held: list = []  # finished futures whose results are gathered at the next progress line, all at once

    def account(futs) -> None:
        results = _gather(client, [f for f in futs if f.status != "error"])  # (a lost result is recomputed)
        for fut in futs:
            _account(fut, results.get(fut.key), members.pop(fut.key), prog, summary, KilledWorker)
            live.pop(fut.key, None)
            fut.release()
        futs.clear()

    for done in ac.batches():
        for fut in done:
            stop_point("runner.result")
            if size is None:  # the first result sizes the remaining batches
                res = _gather(client, [fut]).get(fut.key)
                cost = res["task_time"] / max(res["n"], 1) if isinstance(res, dict) else 1.0
                rest = np.concatenate(rest) if rest else np.empty(0, np.int64)
                size = batch_size(cost, int(rest.size), workers, block)
                log.info("measured %.3g s per sample: %d samples per task", cost, size)
                more = _tail_split(_batches(rest, block, size), block, workers)
                new = submit(more)
                members.update({f.key: b for f, b in zip(new, more)})
                live.update({f.key: f for f in new})
                ac.update(new)
            held.append(fut)
        if on_idle is not None and size is not None and len(members) < workers:
            on_idle()
            on_idle = None
        if prog.due() or any(f.status == "error" for f in done):
            account(held)
            prog.update()
        if "store_failure" in summary:  # the store cannot be written: stop, the rest stays not done
            client.cancel(list(live.values()))
            for key in list(live):
                samples = members.pop(key)
                prog.lost += len(samples)
                summary["lost"].extend(int(i) for i in samples)
            return size
    account(held)
    return size


def _stop_on_store_failure(store, name: str, run: int, client, size, prog: Progress, summary: dict,
                           todo: np.ndarray) -> None:
    """End a run whose tasks cannot write the store: record what can be recorded, raise one line."""
    import contextlib

    from lvuq.errors import StoreError
    from lvuq.sweep.lease import study_lease
    from lvuq.sweep.provenance import end_run

    with study_lease(store, name):  # the lease lost (the store deleted) is the first thing to say
        pass
    left = prog.lost
    with contextlib.suppress(Exception):  # the store may refuse this too
        end_run(store, name, run, client=client, batch=size, ok=prog.ok, failed=prog.failed, lost=prog.lost)
    with contextlib.suppress(Exception):
        status = st.read_status(store, name)[todo]
        left = int(np.sum((status != st.OK) & (status != st.FAILED)))
    raise StoreError(f"{store}/{name}: the workers cannot write the store: {summary['store_failure']}; "
                     f"{left} of {todo.size} samples are not done - run the same command again once "
                     "the store is writable")


def run_samples(client, study, spec_hash: str, task: dict, todo: np.ndarray, x: np.ndarray, summary: dict,
                report: Callable[[str], None], batch: int | None = None, compact: bool = True,
                on_idle: Callable[[], None] | None = None) -> None:
    """Run the samples ``todo`` in batches (:func:`lvuq.sweep.models.run_batch`) and follow them to the end.

    ``batch``: samples per task (rounded up to whole blocks of the store;
    default the study's ``[design] batch``); None sizes tasks from the measured cost of the first ones (:func:`batch_size`):
    one block per task on each worker first, then batches for about
    :data:`TARGET_TASK_SECONDS` of work each. A study finished by the run (no
    sample pending or running) is compacted at the end
    (:mod:`lvuq.sweep.compact`) unless not ``compact``; so is, before the run
    goes on, a big role (:data:`ROLE_COMPACT_BLOCKS`) run with others, which
    then runs first (:func:`_phases`). Rows of a compacted study (or of the
    roles after such a role) are written to its staging group. The run is
    recorded in the study (:mod:`lvuq.sweep.provenance`). Fills
    ``summary["lost"]`` (samples left not done by lost workers or task
    errors), ``summary["failed"]`` (sample -> reason of model failures) and
    ``summary["batch"]`` / ``summary["run"]`` / ``summary["compaction"]`` /
    ``summary["role_compactions"]``. The study's lease (:mod:`lvuq.sweep.lease`) is held
    throughout (the caller's, if it holds it already). ``on_idle`` is called once when the last
    batches run and a worker has nothing left to do (the caller may start
    what comes after the samples there, e.g. the imports of the analysis).
    """
    from lvuq.sweep.lease import study_lease

    with study_lease(task["store"], task["study"]):
        _run_samples(client, study, spec_hash, task, todo, x, summary, report, batch, compact, on_idle)


def _run_samples(client, study, spec_hash: str, task: dict, todo: np.ndarray, x: np.ndarray, summary: dict,
                 report: Callable[[str], None], batch: int | None, compact: bool, on_idle=None) -> None:
    from lvuq.sweep.compact import compact_study, is_compacted
    from lvuq.sweep.provenance import begin_run, end_run

    store, name = task["store"], task["study"]
    todo = np.sort(np.asarray(todo, dtype=np.int64))
    if not todo.size:
        return
    kind = getattr(study, "kind", None)
    if is_compacted(store, name):  # resume a compacted study: its new rows are staged, the rest stays sharded
        compact_study(store, name, force=True, keep_live=True)
    g = st.open_study(store, name)
    block = st.block_of(g)
    if block == 1 and getattr(kind, "near_first", False):  # one sample per chunk: any order can be batched
        todo = near_first(todo, x)
    roles = st.read_arrays(store, name, ["role"])["role"]
    phases = _phases(todo, roles, block) if compact else [(None, todo)]
    run = begin_run(store, name, client=client, submitted=int(todo.size), batch=batch)
    task = dict(task, run=run)
    summary["run"] = run
    workers = n_workers(client)
    batch = batch or getattr(getattr(study, "design", None), "batch", None)
    size = None
    if batch:
        size = -(-int(batch) // block) * block
        if size != batch:
            log.info("batch %d rounded up to %d (whole blocks of %d samples)", batch, size, block)

    def submit(batches):
        keys = [task_key(study, spec_hash, int(b[0]), store, int(b[-1]) + 1, samples=b) for b in batches]
        return client.map(run_batch, [task] * len(batches), [b.tolist() for b in batches],
                          [x[b].tolist() for b in batches], key=keys, pure=False)

    prog = Progress(int(todo.size), report)
    for k, (role, rows) in enumerate(phases):
        size = _run_phase(client, rows, block, size, workers, submit, prog, summary,
                          on_idle if k + 1 == len(phases) else None)
        if "store_failure" in summary:
            _stop_on_store_failure(store, name, run, client, size, prog, summary, todo)
        if k + 1 < len(phases):  # no task in flight: compact the finished role, stage the rows still to run
            status = st.read_status(store, name)[roles == role]
            if np.all((status == st.OK) | (status == st.FAILED)):
                out = compact_study(store, name, force=True, keep_live=True)  # "running": stale, none in flight
                summary.setdefault("role_compactions", []).append(dict(out, role=ROLES[role]))
                report(f"role {ROLES[role]} finished: compacted ({out['files_before']} -> {out['files_after']} "
                       f"files in {out['seconds']:.1f} s); the other roles' rows are staged")
    prog.update(force=True)
    if summary["lost"]:  # only those still not done (a resubmitted task may have finished them)
        status = st.read_status(store, name)
        summary["lost"] = sorted(i for i in set(summary["lost"]) if status[i] != st.OK and status[i] != st.FAILED)
    summary["batch"] = size
    end_run(store, name, run, client=client, batch=size, ok=prog.ok, failed=prog.failed, lost=len(summary["lost"]))
    status = st.read_status(store, name)
    if compact and not np.any((status == st.PENDING) | (status == st.RUNNING)):
        summary["compaction"] = compact_study(store, name)
    if summary["lost"]:
        report(f"{len(summary['lost'])} samples lost to worker deaths (KilledWorker) are not done; "
               "run the same command again to retry them")
    if summary["failed"]:
        report(f"{len(summary['failed'])} samples failed (recorded with their reason; see `lvuq query "
               f"--status failed`); rerun with --retry-failed to try them again")
