"""Running the samples of a study on a Dask cluster.

:func:`run_samples` submits one task per sample that the store does not
record as done, with a deterministic key
``lvuq-<study>-<spec_hash[:8]>-<store hash>-<i>``. Workers write their own
sample's chunks (data first, status last); only the driver writes metadata.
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

from lvuq.sweep import store as st
from lvuq.sweep.models import run_sample

__all__ = ["Progress", "cluster_client", "run_samples", "task_key", "todo_samples"]

log = logging.getLogger(__name__)


def task_key(study, spec_hash: str, i: int, store: str | Path = "") -> str:
    """Deterministic Dask key of sample i: ``lvuq-<study>-<spec_hash[:8]>-<store hash[:6]>-<i>``.

    Two drivers of the same study and store on one scheduler share tasks; the
    store's path is in the key so that the same study run into two stores does not.
    """
    import hashlib

    sh = hashlib.sha1(str(store).encode()).hexdigest()[:6]
    return f"lvuq-{study.name}-{spec_hash[:8]}-{sh}-{i}"


def todo_samples(status: np.ndarray, retry_failed: bool = False) -> np.ndarray:
    """Indices of the samples to submit: not ok (and not failed unless ``retry_failed``)."""
    not_done = status != st.OK
    if not retry_failed:
        not_done &= status != st.FAILED
    return np.flatnonzero(not_done)


@contextlib.contextmanager
def cluster_client(client=None, **connect_options):
    """A client of the cluster the study runs on (:func:`lvuq.sweep.clusters.connect`), closed after.

    A given ``client`` (shared by the studies of a collection) is used as it is and left open;
    ``connect_options`` are those of :func:`~lvuq.sweep.clusters.connect` (options set to None
    are left at its defaults).
    """
    from lvuq.sweep.clusters import connect

    if client is not None:
        yield client
        return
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

    def update(self, force: bool = False) -> None:
        now = time.monotonic()
        line = self.line()
        if (force or now - self.last >= self.every) and line != self.last_line:
            self.last, self.last_line = now, line
            self.report(line)


def run_samples(client, study, spec_hash: str, task: dict, todo: np.ndarray, x: np.ndarray, summary: dict,
                report: Callable[[str], None]) -> None:
    """Submit one task per sample of ``todo`` and follow them to the end.

    Fills ``summary["lost"]`` (samples left not done by lost workers or task
    errors) and ``summary["failed"]`` (sample -> reason of model failures).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    keys = [task_key(study, spec_hash, int(i), task["store"]) for i in todo]
    futures = client.map(run_sample, [task] * len(todo), [int(i) for i in todo], [x[i].tolist() for i in todo],
                         key=keys, pure=False)
    prog = Progress(len(futures), report)
    for fut, res in as_completed(futures, with_results=True, raise_errors=False):
        if fut.status == "error" or isinstance(res, BaseException):
            res = fut.exception()
            prog.lost += 1
            summary["lost"].append(int(fut.key.rsplit("-", 1)[1]))
            if isinstance(res, KilledWorker):
                log.warning("sample task %s lost with its worker (%s); left not done, not a model failure",
                            fut.key, res)
            else:  # an infrastructure error of one task (e.g. the store): not a model failure either
                log.warning("sample task %s raised %s: %s; left as recorded in the store", fut.key,
                            type(res).__name__, res)
        elif res["status"] == "ok":
            prog.ok += 1
        elif res["status"] == "skipped":
            prog.skipped += 1
        else:
            prog.failed += 1
            summary["failed"][res["i"]] = res.get("error", "")
        fut.release()
        prog.update()
    prog.update(force=True)
    if summary["lost"]:
        report(f"{len(summary['lost'])} samples lost to worker deaths (KilledWorker) are not done; "
               "run the same command again to retry them")
    if summary["failed"]:
        report(f"{len(summary['failed'])} samples failed (recorded with their reason; see `lvuq query "
               f"--status failed`); rerun with --retry-failed to try them again")


