"""Handlers of the subcommands that run studies: ``lvuq run`` (a study, a folder or a scan), ``lvuq calibrate``,
``lvuq findings``, ``lvuq init``."""

from __future__ import annotations

from pathlib import Path

from lvuq.cli.common import cluster_options, print_json, quiet_distributed, run_progress, say, store_of, take_over
from lvuq.errors import InputError

#: what the fork server imports last for a run of one study file: that study's model primed (:mod:`lvuq.workflow.workerprime`)
PRIME_MODULE = "lvuq.workflow.workerprime"


def cmd_run(args) -> int:
    """``lvuq run``: progress on stderr, tables and report path on stdout."""
    quiet_distributed(args)
    _err = run_progress(args)
    options = _run_options(args, _err)
    _workers_ahead(args, options)
    from lvuq.workflow.scan import is_scan_file

    if Path(args.study).is_dir() or is_scan_file(args.study):  # a folder of studies or a [scan] file
        return _run_collection(args, options)
    from lvuq.workflow.phases import Phases
    from lvuq.workflow.report import format_tables
    from lvuq.workflow.run import run_study

    phases = Phases()  # since the process started: the interpreter and imports are the start-up phase
    phases.add("start-up", phases.origin)
    summary = run_study(args.study, **options, phases=phases)
    if args.dry_run:
        _err(f"dry run: {len(summary['todo'])} of {summary['n_samples']} samples would run "
             f"(store {summary['store']})")
        trial = summary.get("trial")
        if trial is not None:
            got = ", ".join(f"{k} = {v:.6g}" for k, v in trial["qois"].items()) if trial["ok"] else trial["reason"]
            _err(f"dry run: sample {trial['sample']} evaluated in this process in {trial['seconds']:.3g} s: {got}")
        print_json(summary["rows"], indent=1)
        return 0 if trial is None or trial["ok"] else 1
    c = summary["counts"]
    _err(f"study {summary['study']!r}: {c['ok']} ok, {c['failed']} failed, {c['pending'] + c['running']} "
         f"not done, {summary['wall_time']:.1f} s; store {summary['store']}")
    if _own_local_cluster(args, options) and summary.get("submitted") and summary["wall_time"] < SMALL_STUDY_SECONDS:
        _err("hint: for many small studies, `lvuq cluster start` keeps a local cluster running; the next "
             "`lvuq run` then starts at its first sample")
    if "analysis" in summary:
        print(format_tables(summary["analysis"]))
        print(f"report: {summary['report']}")
    return 1 if summary["lost"] else 0


#: A study that ran in less than this on a local cluster of its own gets the hint of ``lvuq cluster start``.
SMALL_STUDY_SECONDS = 20.0


def _own_local_cluster(args, options: dict) -> bool:
    """Whether the run started a local cluster of its own because it named none and none was kept."""
    from lvuq.cli.common import named_cluster_options

    return not named_cluster_options(args) and options.get("scheduler_file") is None


def _run_options(args, progress) -> dict:
    return dict(store=store_of(args, announce=False), **cluster_options(args, progress), retry_failed=args.retry_failed,
                analysis=not args.no_analysis, report_dir=args.out, dry_run=args.dry_run, progress=progress,
                take_over=take_over(args))


def _workers_ahead(args, options: dict) -> None:
    """Start the fork server of the workers (:mod:`lvuq.sweep.workerfork`) first thing, when the command will
    start a local cluster of its own: it imports what the workers need while this process imports the rest
    of lvuq and checks the study, and then builds and primes a study file's model once for all workers
    (:mod:`lvuq.workflow.workerprime`). A command that stops before its cluster (a bad study file) kills it."""
    if args.dry_run:
        return
    import os

    from lvuq.sweep import workerfork
    from lvuq.workflow import workerprime

    also = (workerfork.REPORT_PRELOAD,) if options["analysis"] else ()
    asked = workerprime.ask(args.study, options["store"]) if Path(args.study).is_file() else {}
    os.environ.update(asked)  # the server's environment, while it starts
    try:
        workerfork.start_for(options["cluster"], options["scheduler"], options["scheduler_file"],
                             also=(*also, PRIME_MODULE) if asked else also)
    finally:
        for name in asked:
            os.environ.pop(name, None)


def _run_collection(args, options: dict) -> int:
    """``lvuq run FOLDER``: progress on stderr; the studies (dry run) or the report path on stdout."""
    from lvuq.workflow.collection import run_collection
    from lvuq.workflow.report import format_tables

    _err = run_progress(args)
    out = run_collection(args.study, **options)
    if args.dry_run:
        for s in out["studies"]:
            _err(f"{s['study']}: {s['to_run']} of {s['n_samples']} samples to run {s['to_run_by_role']}")
        _err(f"dry run: {out['to_run']} of {out['n_samples']} samples in {len(out['studies'])} studies would run")
        print_json(out, indent=1)
        return 0
    lost = sum(len(s.get("lost", [])) for s in out["studies"])
    for s in out["studies"]:
        c = s["counts"]
        _err(f"{s['study']}: {c['ok']} ok, {c['failed']} failed, {c['pending'] + c['running']} not done")
    _err(f"store {out['store']}")
    if "report" in out:
        for s in out["studies"]:
            if "analysis" in s:
                print(f"## {s['study']}\n\n{format_tables(s['analysis'])}\n")
        print(f"report: {out['report']}")
    return 1 if lost else 0


def cmd_calibrate(args) -> int:
    """``lvuq calibrate``: progress on stderr; the posterior table (or JSON) and the report path on stdout."""
    quiet_distributed(args)
    from lvuq.workflow.calibrate import run_calibration
    from lvuq.workflow.calibreport import format_posterior

    def progress(line: str) -> None:
        say(args, f"[lvuq calibrate] {line}")

    doc = run_calibration(args.calibration, report_dir=args.out, progress=progress, **cluster_options(args))
    if args.format == "json":
        print_json(doc)
        return 0
    s = doc["sampler"]
    progress(f"{doc['status']}: {s['steps']} steps x {s['walkers']} walkers, acceptance "
             f"{doc['acceptance_fraction']:.2f}, {doc['wall_time']:.1f} s")
    print(format_posterior(doc))
    if doc.get("check"):
        print(f"posterior check: {doc['check']['coverage']:.0%} of the observations covered by the model")
    print(f"report: {doc['report']}")
    return 0 if doc["status"] == "converged" else 1


def cmd_findings(args) -> int:
    """``lvuq findings``: docs/findings.md (and its figures) from the store; prints the path."""
    from lvuq.workflow.findings import write_findings

    store = store_of(args)
    if not store.is_dir():
        raise InputError(f"lvuq findings: --store {str(store)!r}: no such store")
    print(write_findings(store, args.workflows, args.out))
    return 0


def cmd_init(args) -> int:
    """``lvuq init KIND``: a commented study file to start from (and the mesh it needs); prints the paths."""
    from lvuq.workflow.templates import write_template

    for path in write_template(args.kind, Path(args.out or f"{args.kind}.toml"), force=args.force):
        print(path)
    return 0
