"""Running (and resuming) a study on a Dask cluster: ``lvuq run STUDY.toml``.

The driver parses the study file (nothing is written for a bad one), creates
or extends the study group in the store, and submits one task per sample that
the store does not record as done, with a deterministic key
``lvuq-<study>-<spec_hash[:8]>-<store hash>-<i>``. Workers write their own sample's chunks
(data first, status last); only the driver writes metadata. The store is the
record: re-running the same command resumes, a sample left "running" by an
interrupted run is submitted again, a sample already "ok" is never recomputed
(the task itself checks first). A failed solve is retried once with careful
load stepping inside the task, then recorded as failed with its reason. A
worker that dies is an infrastructure loss: Dask reruns its tasks on other
workers, and a task that keeps killing workers (``KilledWorker``) stays not
done (running or pending; the next run submits it again), never recorded as a
model failure. After the samples, the analysis
runs as a Dask task and the report is written (``lvuq.uq``), unless disabled.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from lvuq.errors import StoreError
from lvuq.sweep import store as st
from lvuq.sweep.design import ROLES, design_rows
from lvuq.sweep.models import run_sample, task_spec
from lvuq.sweep.studyfile import Study, load_study

__all__ = ["analysis_task", "default_store", "run_study", "run_study_cli", "task_key"]

log = logging.getLogger(__name__)


def default_store(study_path: str | Path) -> Path:
    """The default store: ``lvuq-store.zarr`` next to the study file."""
    return Path(study_path).resolve().parent / "lvuq-store.zarr"


def task_key(study: Study, spec_hash: str, i: int, store: str | Path = "") -> str:
    """Deterministic Dask key of sample i: ``lvuq-<study>-<spec_hash[:8]>-<store hash[:6]>-<i>``.

    Two drivers of the same study and store on one scheduler share tasks; the
    store's path is in the key so that the same study run into two stores does not.
    """
    import hashlib

    sh = hashlib.sha1(str(store).encode()).hexdigest()[:6]
    return f"lvuq-{study.name}-{spec_hash[:8]}-{sh}-{i}"


def _with_kl(study: Study, store: Path):
    """The study with its KL inputs (and the basis to store, if newly computed)."""
    if study.random_field is None:
        return study, None
    if st.has_kl(store, study.name):
        n_kl = int(st.open_study(store, study.name)["kl"].attrs["n_kl"])
        return study.with_kl(n_kl), None
    from lvuq.fibers.kl import compute_kl
    from lvuq.fem.mesh import read_mesh

    rf = study.random_field
    t0 = time.perf_counter()
    kwargs = {"tol": rf["tol"]} if "tol" in rf else {}
    basis = compute_kl(read_mesh(study.options["mesh"]), rf["sigma"], rf["length"], **kwargs)
    log.info("KL basis: n_kl = %d in %.1f s", basis.n_kl, time.perf_counter() - t0)
    return study.with_kl(int(basis.n_kl)), basis


def _plan(study: Study, store: Path, retry_failed: bool) -> dict:
    """What a run would do, without writing: existing statuses and new rows (dry run)."""
    spec_hash = study.spec_hash()
    if (store / "zarr.json").is_file() and study.name in st.list_studies(store):
        attrs = st.read_attrs(store, study.name)
        if attrs["spec_hash"] != spec_hash:
            raise StoreError(f"{store}/{study.name}: the study file {study.path} differs from the stored "
                             "study; only extending [design] is allowed")
        a = st.read_arrays(store, study.name, ["status", "role", "role_index", "x"])
        have = {r: int(attrs["design"]["counts"][r]) for r in ROLES}
        new = design_rows(study, have)
    else:
        a = {"status": np.empty(0, np.int8), "role": np.empty(0, np.int8),
             "role_index": np.empty(0, np.int64), "x": np.empty((0, len(study.inputs)))}
        new = design_rows(study)
    status = np.concatenate([a["status"], np.zeros(len(new), np.int8)])
    return {"status": status, "role": np.concatenate([a["role"], new.role]),
            "role_index": np.concatenate([a["role_index"], new.role_index]),
            "x": np.concatenate([a["x"], new.x]), "todo": _todo(status, retry_failed)}


def _todo(status: np.ndarray, retry_failed: bool) -> np.ndarray:
    not_done = status != st.OK
    if not retry_failed:
        not_done &= status != st.FAILED
    return np.flatnonzero(not_done)


@contextlib.contextmanager
def _client(workers: int, threads_per_worker: int, scheduler: str | None, scheduler_file: str | None,
            cluster: str, cluster_config: str | None, client=None):
    """A client of the cluster the study runs on (:func:`lvuq.sweep.clusters.connect`), closed after.

    A given ``client`` (shared by the studies of a collection) is used as it is and left open.
    """
    from lvuq.sweep.clusters import connect

    if client is not None:
        yield client
        return
    handle = connect(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                     threads_per_worker=threads_per_worker, cluster_config=cluster_config)
    try:
        yield handle.client
    finally:
        handle.close()


class _Progress:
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


def run_study(study_path: str | Path, store: str | Path | None = None, workers: int = 2,
              threads_per_worker: int = 1, scheduler: str | None = None, scheduler_file: str | None = None,
              retry_failed: bool = False, analysis: bool = True, report_dir: str | Path | None = None,
              dry_run: bool = False, cluster: str = "local", cluster_config: str | None = None,
              progress: Callable[[str], None] | None = None, client=None) -> dict:
    """Run or resume one study; returns a summary dict.

    Parameters
    ----------
    study_path
        The study file (TOML, SPEC 4.8).
    store
        Zarr store directory (default :func:`default_store`).
    workers, threads_per_worker
        Size of the default local cluster (worker processes, threads each).
    scheduler, scheduler_file
        Use an existing Dask cluster instead (address or scheduler file).
    retry_failed
        Also rerun samples recorded as failed.
    analysis, report_dir
        Run ``lvuq.uq.analysis.analyze_study`` as a Dask task after the samples
        and write the report (default folder ``report-<study>`` next to the store).
    dry_run
        Only list the samples that would run (``summary["todo"]``); writes nothing.
    cluster, cluster_config
        ``"local"`` or ``"slurm"`` (with a cluster file), see :mod:`lvuq.sweep.clusters`.
    progress
        Called with one line of progress text (default: the module logger).
    client
        A connected :class:`distributed.Client` to use (and leave open) instead
        of connecting; the cluster options are then ignored.

    Returns
    -------
    dict with ``study``, ``store``, ``spec_hash``, ``n_samples``, ``counts``
    (status -> n), ``submitted``, ``lost`` (sample indices left not done - pending or running - by
    KilledWorker), ``failed`` (sample -> reason of this run), ``wall_time`` (s),
    ``sample_time`` (s, submission to last sample result),
    ``dashboard``, and ``analysis`` / ``report`` when run.
    """
    t_start = time.perf_counter()
    report = progress or log.info
    study = load_study(study_path)  # a bad study file raises before anything is written
    if client is None and not dry_run:  # so do bad cluster options
        from lvuq.sweep.clusters import check_options

        check_options(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                      threads_per_worker=threads_per_worker, cluster_config=cluster_config)
    store = Path(store).resolve() if store else default_store(study.path)
    study, basis = _with_kl(study, store)
    spec_hash = study.spec_hash()
    summary = {"study": study.name, "store": str(store), "spec_hash": spec_hash}
    if dry_run:
        plan = _plan(study, store, retry_failed)
        summary.update(n_samples=int(plan["status"].shape[0]), todo=plan["todo"].tolist(), dry_run=True,
                       inputs=list(study.input_names),
                       rows=[{"sample": int(i), "role": ROLES[plan["role"][i]],
                              "role_index": int(plan["role_index"][i]),
                              "status": st.STATUS[plan["status"][i]],
                              **dict(zip(study.input_names, map(float, plan["x"][i])))}
                             for i in plan["todo"]])
        return summary
    attrs = st.prepare_study(store, study, spec_hash, kl=basis)
    n = int(attrs["n_samples"])
    arrays = st.read_arrays(store, study.name, ["status", "x"])
    status = arrays["status"]
    todo = _todo(status, retry_failed)
    n_running = int(np.sum(status[todo] == st.RUNNING))
    if n_running:
        report(f"{n_running} samples left 'running' by an interrupted run: submitting them again")
    summary.update(n_samples=n, submitted=int(todo.size), lost=[], failed={})
    if todo.size:
        task = task_spec(study, store, n)
        with _client(workers, threads_per_worker, scheduler, scheduler_file, cluster, cluster_config,
                     client) as client:
            summary["dashboard"] = client.dashboard_link
            report(f"study {study.name!r}: {todo.size} of {n} samples to run; dashboard {client.dashboard_link}")
            t0 = time.perf_counter()
            _run_samples(client, study, spec_hash, task, todo, arrays["x"], summary, report)
            summary["sample_time"] = time.perf_counter() - t0
            if analysis:
                _analysis(client, study, store, report_dir, summary, report)
    elif analysis:
        report(f"study {study.name!r}: all {n} samples already recorded; nothing to run")
        with _client(workers, threads_per_worker, scheduler, scheduler_file, cluster, cluster_config,
                     client) as client:
            _analysis(client, study, store, report_dir, summary, report)
    final = st.read_status(store, study.name)
    summary["counts"] = {name: int(np.sum(final == code)) for code, name in enumerate(st.STATUS)}
    summary["wall_time"] = time.perf_counter() - t_start
    return summary


def _run_samples(client, study, spec_hash, task, todo, x, summary, report) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    keys = [task_key(study, spec_hash, int(i), task["store"]) for i in todo]
    futures = client.map(run_sample, [task] * len(todo), [int(i) for i in todo], [x[i].tolist() for i in todo],
                         key=keys, pure=False)
    prog = _Progress(len(futures), report)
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


def analysis_task(store_path: str, study_name: str) -> tuple[dict, dict]:
    """The analysis as a Dask task: ``(analysis dict, surrogates)``; writes nothing.

    The surrogates are written by the driver (:func:`_analysis`), which keeps
    the rule that only the driver changes the store's metadata.
    """
    from lvuq.uq.analysis import fit_study

    return fit_study(store_path, study_name)


def _analysis(client, study, store, report_dir, summary, report) -> None:
    status = st.read_status(store, study.name)
    pending = int(np.sum((status == st.PENDING) | (status == st.RUNNING)))
    if pending:
        report(f"analysis skipped: {pending} samples are not done yet")
        return
    from lvuq.uq import analysis as an
    from lvuq.uq.report import write_report

    t0 = time.perf_counter()
    out, surrogates = client.submit(analysis_task, str(store), study.name, pure=False).result()
    an.store_surrogates(store, study.name, out, surrogates)
    summary["analysis"] = out
    dest = Path(report_dir) if report_dir else store.parent / f"report-{study.name}"
    summary["report"] = str(write_report(str(store), study.name, dest, analysis=out))
    report(f"analysis and report in {time.perf_counter() - t0:.1f} s: {summary['report']}")


def run_study_cli(args) -> int:
    """Handler of ``lvuq run``: progress on stderr, tables and report path on stdout."""
    import json

    if not getattr(args, "verbose", 0):  # the CLI configures logging; distributed is chatty at INFO
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")  # driver and spawned workers

    def err(line: str) -> None:
        print(f"[lvuq run] {line}", file=sys.stderr, flush=True)

    if Path(args.study).is_dir():
        from lvuq.sweep.collection import run_collection_cli

        return run_collection_cli(args, err)
    summary = run_study(args.study, store=args.store, workers=args.workers,
                        threads_per_worker=args.threads_per_worker, scheduler=args.scheduler,
                        scheduler_file=args.scheduler_file, retry_failed=args.retry_failed,
                        analysis=not args.no_analysis, report_dir=args.report_dir, dry_run=args.dry_run,
                        cluster=args.cluster, cluster_config=args.cluster_config, progress=err)
    if args.dry_run:
        err(f"dry run: {len(summary['todo'])} of {summary['n_samples']} samples would run "
            f"(store {summary['store']})")
        json.dump(summary["rows"], sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    c = summary["counts"]
    err(f"study {summary['study']!r}: {c['ok']} ok, {c['failed']} failed, {c['pending'] + c['running']} "
        f"not done, {summary['wall_time']:.1f} s; store {summary['store']}")
    if "analysis" in summary:
        from lvuq.uq.report import format_tables

        print(format_tables(summary["analysis"]))
        print(f"report: {summary['report']}")
    return 1 if summary["lost"] else 0
