"""Running (and resuming) one study: ``lvuq run STUDY.toml``.

The driver reads the study file (nothing is written for a bad one), checks
the cluster options and builds the model once (:func:`lvuq.sweep.models.preflight`:
an unrunnable study exits before a store or cluster exists), computes the KL
basis of a random-field study, creates or extends the study group in the
store, runs the samples that the store does not record as done
(:func:`lvuq.sweep.runner.run_samples`), then the analysis as a Dask task
(:func:`lvuq.workflow.analysis.fit_study`), stores the surrogates and writes
the report, unless disabled.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from lvuq.errors import StoreError
from lvuq.sweep import store as st
from lvuq.sweep.attachments import has_kl
from lvuq.sweep.lease import study_lease
from lvuq.sweep.models import preflight, task_spec
from lvuq.sweep.prepare import prepare_study, refuse_changed
from lvuq.sweep.runner import cluster_client, n_workers, run_samples, todo_samples
from lvuq.sweep.samples import ROLES
from lvuq.sweep.warmup import warm_up
from lvuq.workflow.analysis import fit_study, merge_parts, store_surrogates
from lvuq.workflow.design import StudyDesign, design_rows
from lvuq.workflow.phases import Phases
from lvuq.workflow.report import render_here, write_report
from lvuq.workflow.study import Study
from lvuq.workflow.studyfile import load_study

__all__ = ["analysis_task", "default_store", "plan", "prefetch_analysis", "prepare",
           "preload_report_on_workers", "run_study"]

log = logging.getLogger(__name__)


def default_store(study_path: str | Path) -> Path:
    """The default store: ``lvuq-store.zarr`` next to the study file."""
    return Path(study_path).resolve().parent / "lvuq-store.zarr"


def _with_kl(study: Study, store: Path):
    """The study with its KL inputs (and the basis to store, if newly computed)."""
    if study.random_field is None:
        return study, None
    if has_kl(store, study.name):
        n_kl = int(st.open_study(store, study.name)["kl"].attrs["n_kl"])
        return study.with_kl(n_kl), None
    from lvuq.fibers.kl import compute_kl
    from lvuq.lv.frame import load_lv_mesh

    rf = study.random_field
    t0 = time.perf_counter()
    kwargs = {"tol": rf["tol"]} if "tol" in rf else {}
    opts = study.options  # the mesh in cm (the correlation length is cm), vertex numbering kept
    from lvuq.models.lvgeometry import template_source

    mesh = load_lv_mesh(template_source(opts), opts.get("units", "cm"), opts.get("groups"),
                        where="[model.groups]").mesh
    basis = compute_kl(mesh, rf["sigma"], rf["length"], **kwargs)
    log.info("KL basis: n_kl = %d in %.1f s", basis.n_kl, time.perf_counter() - t0)
    return study.with_kl(int(basis.n_kl)), basis


def prepare(store: str | Path, study: Study, kl=None) -> dict:
    """Create or extend the study group for the study's own design (driver only); returns its attributes."""
    return prepare_study(store, study, study.spec_hash(), StudyDesign(study), kl=kl)


def plan(study: Study, store: Path, retry_failed: bool = False) -> dict:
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
            "x": np.concatenate([a["x"], new.x]), "todo": todo_samples(status, retry_failed)}


def _dry_run(study: Study, store: Path, retry_failed: bool, summary: dict) -> dict:
    p = plan(study, store, retry_failed)
    summary.update(n_samples=int(p["status"].shape[0]), todo=p["todo"].tolist(), dry_run=True,
                   inputs=list(study.input_names),
                   rows=[{"sample": int(i), "role": ROLES[p["role"][i]], "role_index": int(p["role_index"][i]),
                          "status": st.STATUS[p["status"][i]],
                          **dict(zip(study.input_names, map(float, p["x"][i])))} for i in p["todo"]])
    trial = _trial(study, store, p)
    if trial is not None:
        summary["trial"] = trial
    return summary


def _trial(study: Study, store: Path, p: dict) -> dict | None:
    """One sample of a user model evaluated in this process (the first to run, else sample 0); None for
    kinds that do not evaluate in a dry run (the LV model: its preflight builds it instead)."""
    if not p["status"].size:
        return None
    i = int(p["todo"][0]) if p["todo"].size else 0
    task = task_spec(study, store, int(p["status"].size))
    values = dict(task["fixed"], **dict(zip(task["inputs"], map(float, p["x"][i]))))
    ev = study.kind.dry_run(task, values)
    if ev is None:
        return None
    return {"sample": i, "ok": bool(ev.converged), "reason": ev.reason, "seconds": ev.wall_time,
            "qois": dict(zip(study.qois, ev.y))}


def run_study(study_path: str | Path | Study, store: str | Path | None = None, workers: int = 2,
              threads_per_worker: int = 1, scheduler: str | None = None, scheduler_file: str | None = None,
              retry_failed: bool = False, analysis: bool = True, report_dir: str | Path | None = None,
              dry_run: bool = False, cluster: str = "local", cluster_config: str | None = None,
              progress: Callable[[str], None] | None = None, client=None,
              dashboard_address: str | None = None, checked: bool = False, take_over=False,
              phases: Phases | None = None) -> dict:
    """Run or resume one study; returns a summary dict.

    Parameters
    ----------
    study_path
        The study file (TOML), or a validated :class:`Study` (e.g. a scan point).
    store
        Zarr store directory (default :func:`default_store`).
    workers, threads_per_worker
        Size of the default local cluster (worker processes, threads each).
    scheduler, scheduler_file
        Use an existing Dask cluster instead (address or scheduler file).
    retry_failed
        Also rerun samples recorded as failed.
    analysis, report_dir
        Run the analysis as a Dask task after the samples and write the report
        (default folder ``report-<study>`` next to the store).
    dry_run
        Only list the samples that would run (``summary["todo"]``); writes nothing.
    cluster, cluster_config, dashboard_address
        ``"local"`` or ``"slurm"`` (with a cluster file), see :mod:`lvuq.sweep.clusters`.
    progress
        Called with one line of progress text (default: the module logger).
    client
        A connected :class:`distributed.Client` to use (and leave open) instead
        of connecting; the cluster options are then ignored.
    checked
        The model was already built once by the caller (a collection checks all first).
    take_over
        Take the study's lease even from a live driver (True, or a function asked with the
        holder's description, see :func:`lvuq.sweep.lease.study_lease`); by default a study
        held by another driver is refused (StudyBusyError) before anything is written.
    phases
        The timeline to add this run's phases to (:class:`lvuq.workflow.phases.Phases`; the CLI's
        starts at the process start); default a new one starting now.

    Returns
    -------
    dict with ``study``, ``store``, ``spec_hash``, ``n_samples``, ``counts``
    (status -> n), ``submitted``, ``lost`` (sample indices left not done - pending or running - by
    KilledWorker), ``failed`` (sample -> reason of this run), ``wall_time`` (s),
    ``sample_time`` (s, submission to last sample result),
    ``dashboard``, ``phases`` (name -> start, end, seconds since the timeline's origin; also kept in
    the run record), and ``analysis`` / ``report`` when run.
    """
    t_start = time.perf_counter()
    phases = Phases(origin=time.time()) if phases is None else phases
    t_checks = time.time()
    report = progress or log.info
    # a bad study file raises before anything is written; a Study object (a scan point) is already valid
    study = study_path if isinstance(study_path, Study) else load_study(study_path)
    connect_opts = dict(scheduler=scheduler, scheduler_file=scheduler_file, cluster=cluster, workers=workers,
                        threads_per_worker=threads_per_worker, cluster_config=cluster_config,
                        dashboard_address=dashboard_address)
    if client is None and not dry_run:  # so do bad cluster options
        from lvuq.sweep.clusters import check_options

        check_options(**{k: v for k, v in connect_opts.items() if v is not None})
    store = Path(store).resolve() if store else default_store(study.path)
    summary = {"study": study.name, "store": str(store)}
    if dry_run:
        study, _ = _with_kl(study, store)
        summary["spec_hash"] = study.spec_hash()
        return _dry_run(study, store, retry_failed, summary)
    pending, here = None, False
    if client is None and analysis and _recorded_here(study, store, retry_failed, connect_opts):
        here = True  # every sample recorded: analysis and report in this process, no cluster of its own started
        from lvuq.sweep import workerfork

        workerfork.stop()  # the workers' fork server that the command started first thing is not needed
    elif client is None and analysis:  # the study needs a cluster: it starts while the study is checked
        from lvuq.sweep.clusters import connect_soon

        preload_report_on_workers()

        pending = connect_soon(lambda c: _warm_up(c, study, store, phases),
                               **{k: v for k, v in connect_opts.items() if v is not None})
    try:
        if not checked:
            preflight(task_spec(study, store, 0))  # an unrunnable model: one line, nothing written
        _refuse_changed(study, store)
        if analysis and study.correction:
            _check_low_fidelity(study, store)
        with study_lease(store, study.name, take_over=take_over):  # one driver per study, before any write
            if pending is not None:
                pending.release()  # the warm-up is submitted as soon as the cluster is there
            phases.add("checks", t_checks)
            _run_held(study, store, client, connect_opts, retry_failed, analysis, report_dir, summary, report,
                      phases, pending, here)
    except BaseException:
        if pending is not None:
            pending.discard()  # a failed check or lease: the cluster closed unused (a no-op once it was used)
        raise
    final = st.read_status(store, study.name)
    summary["counts"] = {name: int(np.sum(final == code)) for code, name in enumerate(st.STATUS)}
    summary["wall_time"] = time.perf_counter() - t_start
    summary["phases"] = phases.as_dict()
    if "run" in summary:  # where the time of this command went, in the record of the run it made
        from lvuq.sweep.provenance import record_phases

        record_phases(store, study.name, int(summary["run"]), summary["phases"], phases.origin)
    return summary


def _run_held(study, store, client, connect_opts, retry_failed, analysis, report_dir, summary, report,
              phases: Phases, pending=None, here: bool = False) -> None:
    """The run of :func:`run_study` once it holds the study's lease (``pending``: the cluster being started;
    ``here``: every sample was recorded, the analysis runs in this process unless the lease's holder finds
    samples to run after all)."""
    t_cluster = time.time()

    def connected(cl) -> list:
        """The cluster phase recorded; the warm-up futures (submitted by the pending cluster, or now)."""
        if pending is None:
            phases.add("cluster", _cluster_start(t_cluster, phases, client, connect_opts))
            return _warm_up(cl, study, store, phases)
        phases.add("cluster", _cluster_start(pending.started, phases, client, connect_opts), pending.connected)
        return pending.ready

    if study.design.adaptive:  # nested batches until target_error or max_samples
        with cluster_client(client=client, pending=pending, **connect_opts) as cl:
            warming = connected(cl)
            with phases.phase("sampling"):
                _run_adaptive(cl, study, store, retry_failed, summary, report)
            del warming
            if analysis:
                _analysis(cl, study, store, report_dir, summary, report, phases)
            t_close = time.time()
        phases.add("shutdown", t_close)
    elif not analysis and _finished(study, store, retry_failed):  # a finished study needs no cluster
        report(f"study {study.name!r}: all samples already recorded; nothing to run")
        _finish_compaction(store, study.name, summary)
        summary.update(spec_hash=st.read_attrs(store, study.name)["spec_hash"], submitted=0, lost=[], failed={},
                       n_samples=int(st.read_status(store, study.name).size))
    else:
        ready = _prepare_run(study, store, retry_failed, summary, report, phases)  # while the cluster starts
        if here and not ready["todo"].size:  # nothing to run: no cluster
            _run(None, ready, study, store, summary, report, phases)
            _analysis(None, study, store, report_dir, summary, report, phases)
            return
        with cluster_client(client=client, pending=pending, **connect_opts) as cl:
            warming = connected(cl)  # the workers' warm-up began as soon as the cluster was there
            ahead: list = []  # the analysis imported on idle workers at the end of the samples
            _run(cl, ready, study, store, summary, report, phases,
                 on_idle=(lambda: ahead.extend(_prefetch(cl))) if analysis else None)
            del warming
            if analysis:
                _analysis(cl, study, store, report_dir, summary, report, phases)
            t_close = time.time()
        phases.add("shutdown", t_close)


def _cluster_start(t: float, phases: Phases, client, connect_opts: dict) -> float:
    """When the start of the run's cluster began: ``t``, or, for a local cluster of its own, when this
    process started its workers' fork server (``lvuq run`` does that first thing), if that was in this
    run's timeline."""
    from lvuq.sweep import workerfork

    began = workerfork.started_at()
    if client is None and began is not None and phases.origin <= began < t and workerfork.forks_for(
            connect_opts.get("cluster") or "local", connect_opts.get("scheduler"), connect_opts.get("scheduler_file")):
        return began
    return t


def _refuse_changed(study: Study, store: Path) -> None:
    """A changed study file refused before a cluster starts (:func:`prepare` checks it again)."""
    refuse_changed(store, study, study.spec_hash())  # the StoreError naming the changed keys; reads only


def _check_low_fidelity(study: Study, store: Path) -> None:
    """A correction study's analysis needs the cheaper study in the store: refused before anything runs."""
    low = study.correction["low_fidelity"]
    if not ((store / "zarr.json").is_file() and low in st.list_studies(store)):
        raise StoreError(f"{study.path}: correction.low_fidelity = {low!r}: no such study in {store}; run {low!r} "
                         "first, or both as one collection (or this one with --no-analysis)")


def _recorded_here(study: Study, store: Path, retry_failed: bool, connect_opts: dict) -> bool:
    """Whether this run would start a local cluster of its own only for the analysis and report of a study
    whose samples are all recorded (:func:`_finished`): they then run in this process, as ``lvuq report``
    does, without the 2-3 s of a cluster's start. A kept or named cluster is used as before; a new
    study (no group in the store yet) is not read at all, so that its cluster starts at once."""
    from lvuq.sweep import workerfork

    own = workerfork.forks_for(connect_opts.get("cluster") or "local", connect_opts.get("scheduler"),
                               connect_opts.get("scheduler_file"))
    if not own or study.design.adaptive or not (store / study.name / "zarr.json").is_file():
        return False
    try:
        return _finished(study, store, retry_failed)
    except Exception:  # noqa: BLE001 - a store this cannot read: the run's own checks say what is wrong
        return False


def _finished(study: Study, store: Path, retry_failed: bool) -> bool:
    """Whether the store already holds every sample of the study's design, all done."""
    if not (store / "zarr.json").is_file() or study.name not in st.list_studies(store):
        return False
    if study.random_field is not None and not has_kl(store, study.name):
        return False
    full, _ = _with_kl(study, store)
    attrs = st.read_attrs(store, study.name)
    have = {r: int(attrs["design"]["counts"][r]) for r in ROLES}
    if len(design_rows(full, have)):
        return False
    return todo_samples(st.read_status(store, study.name), retry_failed).size == 0


def _warm_up(client, study: Study, store: Path, phases: Phases | None = None) -> list:
    """One warm-up task per worker of the cluster (:func:`lvuq.sweep.warmup.warm_up`); futures, not awaited.
    Each one that ends adds its span to the phase ``warm-up`` of ``phases``."""
    task = task_spec(study, store, 0)
    workers = list(client.scheduler_info().get("workers", {}))
    futures = [client.submit(warm_up, task, workers=[w], allow_other_workers=False, pure=False,
                             key=f"lvuq-warmup-{study.name}-{k}-{time.time_ns()}") for k, w in enumerate(workers)]
    if phases is not None:
        for f in futures:
            f.add_done_callback(lambda f: _warm_up_phase(f, phases))
    return futures


def _warm_up_phase(future, phases: Phases) -> None:
    """The span of one worker's warm-up (its own clock) into the phase ``warm-up``."""
    try:
        done = future.result() if future.status == "finished" else {}
        log.debug("warm-up of a worker: %s", done)
        if "started_at" in done:
            phases.add("warm-up", float(done["started_at"]), float(done["ended_at"]))
    except Exception as exc:  # noqa: BLE001 - a timeline without it is still one
        log.debug("no warm-up phase: %s: %s", type(exc).__name__, exc)


def _prepare_run(study: Study, store: Path, retry_failed: bool, summary: dict, report, phases: Phases) -> dict:
    """KL basis, store, the samples to run: what :func:`_run` needs, done while the cluster starts (a cluster
    that then fails to start leaves a prepared study, which the next run resumes)."""
    t_prepare = time.time()
    study, basis = _with_kl(study, store)
    spec_hash = study.spec_hash()
    attrs = prepare(store, study, kl=basis)
    n = int(attrs["n_samples"])
    arrays = st.read_arrays(store, study.name, ["status", "x"])
    todo = todo_samples(arrays["status"], retry_failed)
    n_running = int(np.sum(arrays["status"][todo] == st.RUNNING))
    if n_running:
        report(f"{n_running} samples left 'running' by an interrupted run: submitting them again")
    summary.update(spec_hash=spec_hash, n_samples=n, submitted=int(todo.size), lost=[], failed={})
    phases.add("prepare", t_prepare)
    return {"study": study, "spec_hash": spec_hash, "n": n, "x": arrays["x"], "todo": todo}


def _run(client, ready: dict, study: Study, store: Path, summary: dict, report, phases: Phases,
         on_idle=None) -> None:
    """Every sample not done of a prepared study (:func:`_prepare_run`; the cluster is already warming up)."""
    study, n, todo = ready["study"], ready["n"], ready["todo"]
    if not todo.size:
        report(f"study {study.name!r}: all {n} samples already recorded; nothing to run")
        _finish_compaction(store, study.name, summary)
        return
    summary["dashboard"] = client.dashboard_link
    report(f"study {study.name!r}: {todo.size} of {n} samples to run; dashboard {client.dashboard_link}")
    t0 = time.perf_counter()
    with phases.phase("sampling"):
        run_samples(client, study, ready["spec_hash"], task_spec(study, store, n), todo, ready["x"], summary, report,
                    on_idle=on_idle)
    summary["sample_time"] = time.perf_counter() - t0


def _finish_compaction(store: Path, name: str, summary: dict) -> None:
    """A compaction that a killed driver left unfinished, finished (the study then is as after an uninterrupted run)."""
    from lvuq.sweep.compact import finish_compaction

    out = finish_compaction(store, name)
    if out is not None:
        summary["compaction"] = out


def _run_adaptive(client, study: Study, store: Path, retry_failed: bool, summary: dict, report) -> None:
    """KL basis, then the batches of an adaptive design (:func:`lvuq.workflow.adaptive.run_adaptive`)."""
    from lvuq.workflow.adaptive import run_adaptive

    study, basis = _with_kl(study, store)
    summary.update(spec_hash=study.spec_hash(), dashboard=client.dashboard_link)
    run_adaptive(client, study, store, summary["spec_hash"], kl=basis, summary=summary, report=report,
                 retry_failed=retry_failed)


def preload_report_on_workers() -> None:
    """Have the workers of the local clusters this process starts from now on import the analysis and the
    report's figures before they are forked (:func:`lvuq.sweep.workerfork.also_preload`)."""
    from lvuq.sweep import workerfork

    workerfork.also_preload(workerfork.REPORT_PRELOAD)


def prefetch_analysis() -> None:
    """Import the analysis and draw a first figure in this process (a Dask task on workers that have no
    samples left: the analysis and the report's figures that follow start at once)."""
    import numpoly  # noqa: F401 - what the analysis imports on its first call (the PCE's multi-indices,
    import scipy.special  # noqa: F401 - the inputs' inverse CDFs): 0.2-0.3 s of CPU
    import lvuq.workflow.analysis  # noqa: F401
    from lvuq.workflow.plots import prefetch

    prefetch()


def _prefetch(client) -> list:
    """:func:`prefetch_analysis` on every worker, after whatever sample it still runs; futures."""
    workers = list(client.scheduler_info(n_workers=-1).get("workers", {}))
    return [client.submit(prefetch_analysis, workers=[w], allow_other_workers=False, pure=False, priority=-10,
                          key=f"lvuq-prefetch-{k}-{time.time_ns()}") for k, w in enumerate(workers)]


def _render_on(client):
    """Draw a report's figures as Dask tasks, in parallel on the workers (:func:`lvuq.workflow.plots.render_job`)."""
    from lvuq.workflow.plots import render_job

    def render(jobs):
        jobs = [[plot, list(args)] for plot, args in jobs]
        try:
            return client.gather(client.map(render_job, jobs, pure=False)) if jobs else []
        except Exception as exc:  # noqa: BLE001 - e.g. workers without matplotlib: drawn here instead
            log.warning("figures not drawn on the workers (%s: %s); drawing them here", type(exc).__name__, exc)
            return render_here(jobs)

    return render


def analysis_task(store_path: str, study_name: str, part: tuple[int, int] | None = None) -> tuple[dict, dict]:
    """The analysis as a Dask task: ``(analysis dict, surrogates)``; writes nothing. ``part`` ``(k, n)``:
    every n-th QoI from the k-th (:func:`lvuq.workflow.analysis.fit_study`).

    The surrogates are written by the driver (:func:`_analysis`), which keeps
    the rule that only the driver changes the store's metadata.
    """
    return fit_study(store_path, study_name, part=part)


def _analysis_parts(client, study: Study) -> int:
    """Into how many tasks the analysis is split: one per worker, at most one per QoI column, for a study
    whose surrogates are PCEs chosen on its own samples (a correction or an emulator: one task, which
    fits the cheaper study or the Gaussian processes once)."""
    if study.correction or tuple(study.design.surrogates) != ("pce",):
        return 1
    return max(1, min(n_workers(client), len(study.qois)))


def _analysis(client, study, store, report_dir, summary, report, phases: Phases) -> None:
    status = st.read_status(store, study.name)
    pending = int(np.sum((status == st.PENDING) | (status == st.RUNNING)))
    if pending:
        report(f"analysis skipped: {pending} samples are not done yet")
        return
    t0 = time.perf_counter()
    from concurrent.futures import ThreadPoolExecutor

    with phases.phase("analysis"):
        n = 0 if client is None else _analysis_parts(client, study)
        if n == 0:  # no cluster: in this process
            out, surrogates = analysis_task(str(store), study.name)
        elif n == 1:
            out, surrogates = client.submit(analysis_task, str(store), study.name, pure=False).result()
        else:  # the QoIs split over the workers; equal to the analysis in one task
            out, surrogates = merge_parts(client.gather(
                [client.submit(analysis_task, str(store), study.name, (k, n), pure=False) for k in range(n)]))
    summary["analysis"] = out
    dest = Path(report_dir) if report_dir else store.parent / f"report-{study.name}"
    with phases.phase("report"), ThreadPoolExecutor(1) as pool:
        stored = pool.submit(store_surrogates, store, study.name, out, surrogates)  # while the workers draw
        summary["report"] = str(write_report(str(store), study.name, dest, analysis=out,
                                             render=None if client is None else _render_on(client)))
        stored.result()
    report(f"analysis and report in {time.perf_counter() - t0:.1f} s: {summary['report']}")
