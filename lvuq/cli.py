"""The ``lvuq`` command line: argument parsing and one handler per subcommand.

Data (JSON, CSV, Markdown) goes to stdout, progress and logs to stderr; the
exit codes are those of :data:`EXIT_CODES`. This is the only module that
prints, configures logging or sets environment variables; the handlers call
the library (:mod:`lvuq.workflow` for studies, :mod:`lvuq.sweep` for the
store, :mod:`lvuq.problemfile`, :mod:`lvuq.lv`, :mod:`lvuq.fibers`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path
from typing import Sequence

from lvuq import __version__
from lvuq.errors import InputError, LvuqError

__all__ = ["DEFAULT_STORE", "EXIT_CODES", "build_parser", "main", "run"]

log = logging.getLogger("lvuq")

#: The store of every command without ``--store`` when ``LVUQ_STORE`` is not set (in the current folder).
DEFAULT_STORE = "lvuq-store.zarr"
#: Exit code -> meaning (``lvuq --help`` lists them).
EXIT_CODES = {
    0: "success",
    1: "not done: samples lost with their workers, a --dry-run trial sample that failed, a refused confirmation, "
       "a calibration that spent its [sampler] steps before its effective sample size, an unexpected error",
    2: "bad input: a file, key, value or option (one line on stderr names it; nothing is written)",
    130: "interrupted (Ctrl-C); the same command resumes",
}
#: Choices of enumerated options; tests/test_cli.py checks them against their homes in the library.
RESOLUTIONS = ("coarse", "medium", "fine")          # lvuq.lv.geometry.RESOLUTIONS
ROLES = ("collocation", "validation", "qmc")        # lvuq.sweep.samples.ROLES
STATUSES = ("pending", "running", "ok", "failed")   # lvuq.sweep.store.STATUS
CLUSTERS = ("local", "slurm")                       # lvuq.sweep.clusters
INIT_KINDS = ("model-a", "model-b", "ishigami", "python", "command")  # lvuq.workflow.templates.TEMPLATES

DESCRIPTION = """\
lvuq: uncertainty quantification of left-ventricle passive mechanics.

Describe a study in a TOML file - the model (lvuq's finite-element LV, an
analytic test function, or your own Python function or program), its
uncertain inputs and a sample design - and lvuq runs every sample as a task
on a Dask cluster (a local one by default), records the results in a Zarr
store, and fits polynomial chaos surrogates for statistics, Sobol indices and
a report. A run that stops resumes where it stopped.

  lvuq init model-a           write model-a.toml (and the mesh it needs) to start from
  lvuq run model-a.toml       run or resume it: statistics and Sobol tables, a report
  lvuq status                 what the store holds
  lvuq solve problem.toml     one forward finite-element solve
"""


def _epilog() -> str:
    codes = "\n".join(f"  {code:<4} {text}" for code, text in EXIT_CODES.items())
    return (f"The store: --store PATH, else $LVUQ_STORE, else ./{DEFAULT_STORE} (printed when used).\n"
            "-v (more logging) and -q (quieter) go before or after the command.\n\n"
            f"exit codes:\n{codes}")


def _say(args, line: str) -> None:
    """A progress line on stderr, unless -q."""
    if not getattr(args, "quiet", 0):
        print(line, file=sys.stderr, flush=True)


def _store(args, say: bool = True) -> Path:
    """The store of a command: ``--store``, else ``$LVUQ_STORE``, else ``./lvuq-store.zarr``.

    A default store is named on stderr (``say``; ``lvuq run`` names it in its own summary line).
    """
    if args.store:
        return Path(args.store)
    env = os.environ.get("LVUQ_STORE")
    path = Path(env or DEFAULT_STORE)
    if say:
        _say(args, f"lvuq: store {path}" + (" (LVUQ_STORE)" if env else ""))
    return path


def _study(args, store: Path) -> str:
    """``--study``, or the one study of the store."""
    if args.study:
        return args.study
    from lvuq.sweep import store as st

    studies = st.list_studies(store)
    if len(studies) != 1:
        raise InputError(f"lvuq {args.command}: --study is required: {store} holds "
                         f"{len(studies)} studies ({', '.join(studies) or 'none'})")
    return studies[0]


def _print_json(obj, indent: int = 2) -> None:
    json.dump(obj, sys.stdout, indent=indent, allow_nan=True)
    sys.stdout.write("\n")


# --------------------------------------------------------------------- solve
def _cmd_solve(args) -> int:
    from lvuq.problemfile import solve_problem_file

    summary = solve_problem_file(Path(args.problem))
    _print_json(summary)
    return 0


# ---------------------------------------------------------------------- mesh
def _cmd_mesh(args) -> int:
    from lvuq.lv import geometry

    if args.mesh_command == "generate":
        written = geometry.generate_shipped_meshes(Path(args.out), resolutions=args.resolution, layers=args.layers)
        _print_json(written)
        return 0
    if args.mesh_command == "info":
        groups = dict(_group_pair(g) for g in (args.group or []))
        _print_json(geometry.mesh_info(Path(args.mesh), units=args.units, groups=groups or None))
        return 0
    raise InputError("lvuq mesh: give a subcommand: generate or info")


def _group_pair(text: str) -> tuple[str, str | int]:
    """``--group ENDO=endocardium`` or ``--group ENDO=6`` (a gmsh physical tag)."""
    name, sep, target = text.partition("=")
    if not sep or not name or not target:
        raise InputError(f"lvuq mesh info: --group = {text!r}: use LVNAME=MESHNAME or LVNAME=TAG")
    return name, int(target) if target.isdigit() else target


# --------------------------------------------------------------------- shape
def _cmd_shape(args) -> int:
    from lvuq.lv import shapepca

    if args.shape_command == "modes":
        _print_json(shapepca.make_modes_file(args.mesh, args.surfaces, args.out, args.modes, args.units))
        return 0
    if args.shape_command == "surface":
        _print_json(shapepca.write_template_surface(args.mesh, args.out))
        return 0
    raise InputError("lvuq shape: give a subcommand: modes or surface")


# ----------------------------------------------------------------------- run
def _quiet_distributed(args) -> None:
    if not getattr(args, "verbose", 0):  # distributed is chatty at INFO: driver and spawned workers
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")


def _progress(args):
    """The progress callback of ``lvuq run``: ``[lvuq run] ...`` lines on stderr, none with -q."""
    def progress(line: str) -> None:
        _say(args, f"[lvuq run] {line}")

    return progress


def _run_options(args, progress) -> dict:
    return dict(store=_store(args, say=False), workers=args.workers, threads_per_worker=args.threads_per_worker,
                scheduler=args.scheduler, scheduler_file=args.scheduler_file, cluster=args.cluster,
                cluster_config=args.cluster_config, retry_failed=args.retry_failed,
                analysis=not args.no_analysis, report_dir=args.out, dry_run=args.dry_run,
                dashboard_address=args.dashboard_address, progress=progress, take_over=_take_over(args))


def _take_over(args):
    """``--take-over``: False, True (``--yes``) or a function that asks on stderr and reads the answer on stdin."""
    if not getattr(args, "take_over", False):
        return False
    if args.yes:
        return True

    def ask(line: str) -> bool:
        print(f"lvuq: {line}", file=sys.stderr)
        print("lvuq: take its lease over? Only if that driver is gone (its writes would clash) [y/N] ",
              end="", file=sys.stderr, flush=True)
        try:
            answer = sys.stdin.readline() if sys.stdin is not None else ""
        except (OSError, ValueError):  # no stdin: refuse
            answer = ""
        if not answer:
            print("(no answer on stdin)", file=sys.stderr)
        return answer.strip().lower() in ("y", "yes")

    return ask


def _cmd_run(args) -> int:
    """``lvuq run``: progress on stderr, tables and report path on stdout."""
    _quiet_distributed(args)
    from lvuq.workflow.scan import is_scan_file

    if Path(args.study).is_dir() or is_scan_file(args.study):  # a folder of studies or a [scan] file
        return _run_collection(args)
    from lvuq.workflow.phases import Phases
    from lvuq.workflow.report import format_tables
    from lvuq.workflow.run import run_study

    _err = _progress(args)
    phases = Phases()  # since the process started: the interpreter and imports are the start-up phase
    phases.add("start-up", phases.origin)
    summary = run_study(args.study, **_run_options(args, _err), phases=phases)
    if args.dry_run:
        _err(f"dry run: {len(summary['todo'])} of {summary['n_samples']} samples would run "
             f"(store {summary['store']})")
        trial = summary.get("trial")
        if trial is not None:
            got = ", ".join(f"{k} = {v:.6g}" for k, v in trial["qois"].items()) if trial["ok"] else trial["reason"]
            _err(f"dry run: sample {trial['sample']} evaluated in this process in {trial['seconds']:.3g} s: {got}")
        _print_json(summary["rows"], indent=1)
        return 0 if trial is None or trial["ok"] else 1
    c = summary["counts"]
    _err(f"study {summary['study']!r}: {c['ok']} ok, {c['failed']} failed, {c['pending'] + c['running']} "
         f"not done, {summary['wall_time']:.1f} s; store {summary['store']}")
    if "analysis" in summary:
        print(format_tables(summary["analysis"]))
        print(f"report: {summary['report']}")
    return 1 if summary["lost"] else 0


def _run_collection(args) -> int:
    """``lvuq run FOLDER``: progress on stderr; the studies (dry run) or the report path on stdout."""
    from lvuq.workflow.collection import run_collection
    from lvuq.workflow.report import format_tables

    _err = _progress(args)
    out = run_collection(args.study, **_run_options(args, _err))
    if args.dry_run:
        for s in out["studies"]:
            _err(f"{s['study']}: {s['to_run']} of {s['n_samples']} samples to run {s['to_run_by_role']}")
        _err(f"dry run: {out['to_run']} of {out['n_samples']} samples in {len(out['studies'])} studies would run")
        _print_json(out, indent=1)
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


# ------------------------------------------------------------- status/query
def _cmd_status(args) -> int:
    from lvuq.sweep import store as st
    from lvuq.sweep.query import status_counts
    from lvuq.sweep.samples import ROLES

    store = _store(args)
    studies = [args.study] if args.study else st.list_studies(store)
    out = {s: status_counts(store, s) for s in studies}
    if args.format == "json":
        _print_json(out)
        return 0
    if not studies:
        print(f"{store}: no studies")
    w = max(len(r) for r in ROLES + ("total",))
    for s, c in out.items():
        print(f"study {s} ({c['model']}): {c['n_samples']} samples")
        print("  " + "role".ljust(w) + "".join(f"{x:>9}" for x in st.STATUS))
        for r, row in c["by_role"].items():
            print("  " + r.ljust(w) + "".join(f"{row[x]:>9}" for x in st.STATUS))
        print("  " + "total".ljust(w) + "".join(f"{c['counts'][x]:>9}" for x in st.STATUS))
        print(f"  layout {c['layout']}, {len(c['runs'])} runs")
        print("  " + _lease_line(c.get("lease")))
        for run in c["runs"]:
            print("  " + _run_line(run))
    return 0


def _lease_line(lease: dict | None) -> str:
    from lvuq.sweep.lease import describe

    if lease is None:
        return "lease: never taken"
    who = describe(lease) if lease.get("pid") is not None else "an unreadable record"
    if lease["state"] == "held":
        return f"lease: held by {who}, {lease.get('command', '')!r}"
    if lease["state"] == "stale":
        return f"lease: stale ({lease['why']}), last held by {who}; the next driver takes it over"
    return f"lease: free, last held by pid {lease.get('pid')} on host {lease.get('host')} ({lease['why']})"


def _run_line(run: dict) -> str:
    import time as _time

    def t(x):
        return _time.strftime("%Y-%m-%d %H:%M:%S", _time.localtime(x)) if x else "not ended (killed?)"

    return (f"run {run['index']} {run['id']}: {t(run['started'])} -> {t(run.get('ended'))}, host {run['host']}, "
            f"lvuq {run['lvuq_version']}, {run.get('cluster', {}).get('kind', '?')}, batch {run.get('batch')}, "
            f"{run['submitted']} submitted, {run['recorded']} recorded now")


def _cmd_compact(args) -> int:
    """``lvuq compact``: merge the per-sample chunks of finished studies into shards; JSON on stdout."""
    from lvuq.errors import StudyBusyError
    from lvuq.sweep import store as st
    from lvuq.sweep.compact import compact_study
    from lvuq.sweep.lease import study_lease

    store = _store(args)
    studies = [args.study] if args.study else st.list_studies(store)
    out, busy = {}, []
    for s in studies:  # each under its lease; a study another driver holds is left alone
        try:
            with study_lease(store, s, take_over=_take_over(args)):
                out[s] = compact_study(store, s, force=args.force)
        except StudyBusyError as exc:
            if len(studies) == 1:
                raise
            print(f"lvuq: {exc}; not compacted", file=sys.stderr)
            busy.append(s)
    _print_json(out)
    if busy:
        raise StudyBusyError(f"{len(busy)} studies not compacted, their drivers are running: {', '.join(busy)}")
    return 0


def _cmd_query(args) -> int:
    """``lvuq query``: CSV or JSON records on stdout (full float precision, NaN -> null)."""
    from lvuq.jsonsafe import to_json
    from lvuq.sweep.query import records, write_csv

    store = _store(args)
    if args.calibration:
        from lvuq.workflow.calibrate import calibration_records

        df = calibration_records(store, args.calibration)
    else:
        df = records(store, _study(args, store), role=args.role, status=args.status)
    if args.format == "json":
        _print_json(to_json(df.to_dict(orient="records")), indent=1)
    else:
        write_csv(df, sys.stdout)
    return 0


# ------------------------------------------------------------ analyze/report
def _cmd_analyze(args) -> int:
    """``lvuq analyze``: JSON (without the density grids) or Markdown on stdout."""
    from lvuq.workflow.analysis import analyze_study
    from lvuq.workflow.report import format_emulators, format_moments, format_selection, format_tables

    store = _store(args)
    analysis = analyze_study(store, _study(args, store), sparse=args.sparse)
    if args.format == "markdown":
        parts = [format_tables(analysis), format_moments(analysis), format_selection(analysis),
                 format_emulators(analysis)]
        sys.stdout.write("\n\n".join(p for p in parts if p) + "\n")
        return 0
    _print_json({k: ({kk: vv for kk, vv in v.items() if kk != "density"} if k != "_study" and isinstance(v, dict)
                     and "density" in v else v) for k, v in analysis.items()})
    return 0


def _cmd_report(args) -> int:
    """``lvuq report``: writes the report and prints its path."""
    from lvuq.workflow.report import write_report

    store = _store(args)
    print(write_report(store, _study(args, store), args.out))
    return 0


# ----------------------------------------------------------------- calibrate
def _cmd_calibrate(args) -> int:
    """``lvuq calibrate``: progress on stderr; the posterior table (or JSON) and the report path on stdout."""
    _quiet_distributed(args)
    from lvuq.workflow.calibrate import run_calibration
    from lvuq.workflow.calibreport import format_posterior

    def progress(line: str) -> None:
        _say(args, f"[lvuq calibrate] {line}")

    doc = run_calibration(args.calibration, report_dir=args.out, progress=progress, workers=args.workers,
                          threads_per_worker=args.threads_per_worker, scheduler=args.scheduler,
                          scheduler_file=args.scheduler_file, cluster=args.cluster,
                          cluster_config=args.cluster_config, dashboard_address=args.dashboard_address)
    if args.format == "json":
        _print_json(doc)
        return 0
    s = doc["sampler"]
    progress(f"{doc['status']}: {s['steps']} steps x {s['walkers']} walkers, acceptance "
             f"{doc['acceptance_fraction']:.2f}, {doc['wall_time']:.1f} s")
    print(format_posterior(doc))
    if doc.get("check"):
        print(f"posterior check: {doc['check']['coverage']:.0%} of the observations covered by the model")
    print(f"report: {doc['report']}")
    return 0 if doc["status"] == "converged" else 1


# ------------------------------------------------------------------ findings
def _cmd_findings(args) -> int:
    """``lvuq findings``: docs/findings.md (and its figures) from the store; prints the path."""
    from lvuq.workflow.findings import write_findings

    store = _store(args)
    if not store.is_dir():
        raise InputError(f"lvuq findings: --store {str(store)!r}: no such store")
    print(write_findings(store, args.workflows, args.out))
    return 0


# ------------------------------------------------------------------------ kl
def _positive(option: str, value) -> float:
    if value is None or not math.isfinite(value) or value <= 0:
        raise InputError(f"lvuq kl: {option} = {value!r}: must be a positive number")
    return float(value)


def _cmd_kl(args) -> int:
    """``lvuq kl``: the KL basis summary as JSON; ``--vtu`` / ``--png`` pictures of sample fields."""
    from lvuq.fem.mesh import read_mesh
    from lvuq.fibers.kl import compute_kl
    from lvuq.fibers.klplots import plot_fiber_samples, write_samples_vtu

    sigma = _positive("--sigma", args.sigma)
    length = _positive("--length", args.length)
    tol = None if args.tol is None else _positive("--tol", args.tol)
    if tol is not None and tol >= 1:
        raise InputError(f"lvuq kl: --tol = {tol!r}: must be below 1 (relative residual trace)")
    png_lengths = [_positive("--png-lengths", v) for v in (args.png_lengths or [length])]
    if args.samples < 0:
        raise InputError(f"lvuq kl: --samples = {args.samples!r}: must be >= 0")
    if not Path(args.mesh).is_file():
        raise InputError(f"lvuq kl: MESH = {args.mesh!r}: no such file")
    mesh = read_mesh(args.mesh)
    basis = compute_kl(mesh, sigma, length, tol=tol)
    doc = {"mesh": str(args.mesh), **basis.summary()}
    if args.vtu:
        write_samples_vtu(mesh, basis, args.vtu, n_samples=args.samples, rng=args.seed)
        doc["vtu"] = str(args.vtu)
    if args.png:
        plot_fiber_samples(mesh, lengths=png_lengths, sigma=sigma, n_samples=max(args.samples, 1),
                           path=args.png, rng=args.seed, tol=tol, bases={length: basis})
        doc["png"] = str(args.png)
    _print_json(doc)
    return 0


# ------------------------------------------------------------------- cluster
def _cmd_cluster(args) -> int:
    from lvuq.sweep.clusters import job_script

    if args.cluster_command == "job-script":
        if not args.verbose:  # the scheduler built for the script is chatty at INFO
            import distributed  # noqa: F401 - configures its loggers on import

            logging.getLogger("distributed").setLevel(logging.WARNING)
        sys.stdout.write(job_script(args.cluster_config, dashboard_address=args.dashboard_address).rstrip("\n") + "\n")
        return 0
    raise InputError("lvuq cluster: give a subcommand: job-script")


# ---------------------------------------------------------------------- init
def _cmd_init(args) -> int:
    """``lvuq init KIND``: a commented study file to start from (and the mesh it needs); prints the paths."""
    from lvuq.workflow.templates import write_template

    for path in write_template(args.kind, Path(args.out or f"{args.kind}.toml"), force=args.force):
        print(path)
    return 0


# --------------------------------------------------------------------- store
def _cmd_store(args) -> int:
    """``lvuq store delete``: remove one study from the store, after asking."""
    from lvuq.sweep import store as st
    from lvuq.sweep.delete import delete_study, live_driver

    if args.store_command != "delete":
        raise InputError("lvuq store: give a subcommand: delete")
    store = _store(args)
    n = int(st.open_study(store, args.study).attrs.get("n_samples", 0))  # an unknown study: the known ones
    holder = live_driver(store, args.study)
    if holder:
        raise InputError(f"lvuq store delete: study {args.study!r} is being run by {holder}; stop that run first")
    if not args.yes:
        print(f"delete study {args.study!r} ({n} samples) from {store}? [y/N] ", end="", file=sys.stderr, flush=True)
        answer = sys.stdin.readline().strip().lower()
        if answer not in ("y", "yes"):
            _say(args, "lvuq: nothing deleted")
            return 1
    _print_json(delete_study(store, args.study))
    return 0


def _common(parser: argparse.ArgumentParser, top: bool = False) -> None:
    """-v / -q, on the top-level parser and (without defaults, so they add to it) on every subcommand."""
    default = {} if top else {"default": argparse.SUPPRESS}
    parser.add_argument("-v", "--verbose", action="count", help="more logging on stderr (repeatable)",
                        **({"default": 0} if top else default))
    parser.add_argument("-q", "--quiet", action="count", help="no progress lines, only warnings and errors",
                        **({"default": 0} if top else default))


def _store_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", default=None, metavar="PATH",
                        help=f"Zarr store (default: $LVUQ_STORE, else ./{DEFAULT_STORE})")


def _take_over_options(p) -> None:
    p.add_argument("--take-over", action="store_true",
                   help="take the study's lease from a driver that still looks alive (asks first; for a driver "
                        "that is gone but whose heartbeat is younger than the timeout)")
    p.add_argument("--yes", action="store_true", help="with --take-over: do not ask")


def build_parser() -> argparse.ArgumentParser:
    """The ``lvuq`` argument parser (the CLI reference of the docs is generated from it)."""
    p = argparse.ArgumentParser(prog="lvuq", description=DESCRIPTION, epilog=_epilog(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"lvuq {__version__}")
    _common(p, top=True)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def command(name: str, help: str, description: str | None = None) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=help, description=description or help[:1].upper() + help[1:] + ".")
        _common(c)
        return c

    n = command("init", "write a commented study file to start from")
    n.add_argument("kind", choices=INIT_KINDS, help="model-a, model-b (LV studies, with the coarse mesh "
                   "written beside the file), ishigami (an analytic model), python, command (your own model, "
                   "with an example model file beside the study file)")
    n.add_argument("--out", default=None, metavar="FILE", help="the study file to write (default: KIND.toml)")
    n.add_argument("--force", action="store_true", help="overwrite an existing file")
    n.set_defaults(func=_cmd_init)

    s = command("solve", "one forward FE solve from a problem file; prints a JSON summary")
    s.add_argument("problem", help="problem file (TOML)")
    s.set_defaults(func=_cmd_solve)

    m = command("mesh", "generate the bundled LV meshes or print a mesh's reference QoIs")
    msub = m.add_subparsers(dest="mesh_command", metavar="MESHCOMMAND")
    g = msub.add_parser("generate", help="write the idealised LV meshes (deterministic)",
                        description="Write the idealised LV meshes lv-<resolution>.msh (deterministic).")
    _common(g)
    g.add_argument("--out", required=True, metavar="FOLDER", help="output folder")
    g.add_argument("--resolution", action="append", default=None, choices=RESOLUTIONS,
                   help="resolution (repeatable; default: all)")
    g.add_argument("--layers", type=int, default=None, metavar="N",
                   help="N cell layers through the wall on the resolution's surface mesh: writes lv-<resolution>-lN.msh")
    i = msub.add_parser("info", help="size, groups and reference QoIs of a mesh (JSON)",
                        description="Size, groups and reference QoIs of a mesh (JSON).")
    _common(i)
    i.add_argument("mesh")
    i.add_argument("--units", choices=["cm", "mm", "m"], default="cm", help="length unit of the mesh file")
    i.add_argument("--group", action="append", metavar="LVNAME=MESHNAME",
                   help="map an LV group to the mesh's group name or gmsh tag (repeatable)")
    m.set_defaults(func=_cmd_mesh)

    sh = command("shape", "shape modes of a mesh from registered surfaces (for [model.shape])")
    shsub = sh.add_subparsers(dest="shape_command", metavar="SHAPECOMMAND")
    sm = shsub.add_parser("modes", help="PCA of registered surfaces, extended into the volume: a modes file",
                          description="PCA of registered surfaces, extended into the volume: a modes file (.npz).")
    _common(sm)
    sm.add_argument("mesh", help="the template mesh (the study's mesh)")
    sm.add_argument("--from", dest="surfaces", nargs="+", required=True, metavar="SURFACE",
                    help="registered surface meshes: the template surface's vertices, in its order")
    sm.add_argument("--out", required=True, metavar="FILE", help="the modes file to write (.npz)")
    sm.add_argument("--modes", type=int, default=None, metavar="K", help="keep the K largest modes (default: all)")
    sm.add_argument("--units", choices=["cm", "mm", "m"], default="cm", help="length unit of the mesh and surfaces")
    ss = shsub.add_parser("surface", help="write the template surface whose vertex order registered surfaces need",
                          description="Write the template surface whose vertex order registered surfaces need.")
    _common(ss)
    ss.add_argument("mesh")
    ss.add_argument("--out", required=True, metavar="FILE",
                    help="surface file (any meshio format, e.g. .vtk, .vtu, .ply)")
    sh.set_defaults(func=_cmd_shape)

    r = command("run", "run or resume a study (Dask, Zarr store); prints statistics and Sobol tables")
    r.add_argument("study", help="study file (TOML), scan file ([scan] table) or folder of study files")
    _store_option(r)
    r.add_argument("--workers", type=int, default=2, help="local cluster worker processes (default 2)")
    r.add_argument("--threads-per-worker", type=int, default=1, help="threads per local worker (default 1)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of an existing Dask scheduler")
    r.add_argument("--scheduler-file", default=None, metavar="FILE", help="scheduler file of an existing Dask cluster")
    r.add_argument("--cluster", default="local", choices=CLUSTERS, help="the cluster lvuq starts (default local)")
    r.add_argument("--cluster-config", default=None, metavar="FILE",
                   help="TOML with cluster options: [slurm], [security] (TLS credentials), [dashboard], [local]")
    r.add_argument("--dashboard-address", default=None, metavar="HOST:PORT",
                   help="expose the dashboard of a cluster lvuq starts here, e.g. 0.0.0.0:8787 "
                        "(default: loopback, any free port)")
    r.add_argument("--retry-failed", action="store_true", help="rerun samples recorded as failed")
    r.add_argument("--no-analysis", action="store_true", help="skip the analysis and report after the samples")
    r.add_argument("--dry-run", action="store_true", help="list the samples that would run and write nothing; "
                   "a python or command model is evaluated once, in this process, at the first of them")
    r.add_argument("--out", default=None, metavar="FOLDER",
                   help="the report's folder (default: report-<study> beside the store)")
    r.add_argument("--report-dir", dest="out", help=argparse.SUPPRESS)  # the earlier name of --out
    _take_over_options(r)
    r.set_defaults(func=_cmd_run)

    st = command("status", "counts per status and role, and the runs of each study")
    _store_option(st)
    st.add_argument("--study", default=None, help="only this study (default: all)")
    st.add_argument("--format", choices=["text", "json"], default="text")
    st.set_defaults(func=_cmd_status)

    cp = command("compact", "merge a study's per-sample chunk files into a few shards (crash-safe)")
    _store_option(cp)
    cp.add_argument("--study", default=None, help="only this study (default: all)")
    cp.add_argument("--force", action="store_true", help="even with samples recorded as running (no run active)")
    _take_over_options(cp)
    cp.set_defaults(func=_cmd_compact)

    q = command("query", "one row per sample (CSV or JSON), or per step and walker of a calibration's chains")
    _store_option(q)
    q.add_argument("--study", default=None, help="the study (default: the store's only study)")
    q.add_argument("--calibration", default=None, metavar="NAME",
                   help="the chains of this calibration (input units) instead of a study's samples")
    q.add_argument("--format", choices=["csv", "json"], default="csv")
    q.add_argument("--role", default=None, choices=ROLES, help="only this role")
    q.add_argument("--status", default=None, choices=STATUSES, help="only this status")
    q.set_defaults(func=_cmd_query)

    a = command("analyze", "PCE, model selection, statistics, Sobol indices, QMC check")
    _store_option(a)
    a.add_argument("--study", default=None, help="the study (default: the store's only study)")
    a.add_argument("--format", choices=["json", "markdown"], default="json")
    a.add_argument("--sparse", choices=["none", "lars", "omp"], default="none",
                   help="also fit a sparse PCE (LARS or OMP) and report it")
    a.set_defaults(func=_cmd_analyze)

    rp = command("report", "write a Markdown report with tables and figures")
    _store_option(rp)
    rp.add_argument("--study", default=None, help="the study (default: the store's only study)")
    rp.add_argument("--out", default=None, metavar="FOLDER", help="output folder (default: report-<study> beside the store)")
    rp.set_defaults(func=_cmd_report)

    so = command("store", "manage the studies of a store")
    ssub = so.add_subparsers(dest="store_command", metavar="STORECOMMAND")
    d = ssub.add_parser("delete", help="delete one study (asks first; refused while a run holds it)",
                        description="Delete one study from the store, leaving the others as they are. Asks "
                                    "first unless --yes; refused while a driver runs the study.")
    _common(d)
    _store_option(d)
    d.add_argument("--study", required=True, help="the study to delete")
    d.add_argument("--yes", action="store_true", help="do not ask")
    so.set_defaults(func=_cmd_store)

    cb = command("calibrate", "posterior of a stored study's inputs given observed QoIs (MCMC on its surrogates)")
    cb.add_argument("calibration", help="calibration file (TOML; its [calibration] table names the store and study)")
    cb.add_argument("--format", choices=["text", "json"], default="text")
    cb.add_argument("--out", default=None, metavar="FOLDER",
                    help="the report's folder (default: calibration-<name> beside the store)")
    cb.add_argument("--report-dir", dest="out", help=argparse.SUPPRESS)
    cb.add_argument("--workers", type=int, default=2, help="local cluster worker processes of the posterior check")
    cb.add_argument("--threads-per-worker", type=int, default=1, help="threads per local worker (default 1)")
    cb.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of an existing Dask scheduler")
    cb.add_argument("--scheduler-file", default=None, metavar="FILE", help="scheduler file of an existing Dask cluster")
    cb.add_argument("--cluster", default="local", choices=CLUSTERS, help="the cluster lvuq starts (default local)")
    cb.add_argument("--cluster-config", default=None, metavar="FILE", help="TOML with cluster options, as for lvuq run")
    cb.add_argument("--dashboard-address", default=None, metavar="HOST:PORT", help="as for lvuq run")
    cb.set_defaults(func=_cmd_calibrate)

    fd = command("findings", "docs/findings.md from the store: lvuq's results against the original study")
    _store_option(fd)
    fd.add_argument("--workflows", default="workflows", help="folder with scans/ and discretisation/ (default: workflows)")
    fd.add_argument("--out", default="docs/findings.md", metavar="FILE",
                    help="the document (default docs/findings.md; figures go to findings/ beside it)")
    fd.set_defaults(func=_cmd_findings)

    k = command("kl", "Karhunen-Loeve basis of a random fiber-angle field on a mesh")
    k.add_argument("mesh")
    k.add_argument("--sigma", type=float, required=True, help="field std (rad)")
    k.add_argument("--length", type=float, required=True, help="correlation length (cm)")
    k.add_argument("--format", choices=["json"], default="json")
    k.add_argument("--tol", type=float, default=None, help="pivoted-Cholesky relative residual tolerance")
    k.add_argument("--vtu", default=None, metavar="FILE", help="write sample fiber fields to this VTU")
    k.add_argument("--png", default=None, metavar="FILE", help="write a picture of sample epicardial fibers")
    k.add_argument("--png-lengths", type=float, nargs="+", default=None, metavar="L",
                   help="correlation lengths (cm) side by side in --png (default: --length)")
    k.add_argument("--samples", type=int, default=3, help="number of sample fields for --vtu/--png")
    k.add_argument("--seed", type=int, default=0)
    k.set_defaults(func=_cmd_kl)

    c = command("cluster", "inspect a cluster file (e.g. the SLURM job script) without starting jobs")
    csub = c.add_subparsers(dest="cluster_command", metavar="CLUSTERCOMMAND")
    js = csub.add_parser("job-script", help="print the SLURM job script --cluster slurm would submit (submits nothing)",
                         description="Print the SLURM job script --cluster slurm would submit (submits nothing).")
    _common(js)
    js.add_argument("--cluster-config", required=True, metavar="FILE", help="cluster file with a [slurm] table")
    js.add_argument("--dashboard-address", default=None, metavar="HOST:PORT", help="as for lvuq run")
    c.set_defaults(func=_cmd_cluster)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 2 bad input, 1 other errors)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage
        return int(exc.code or 0)
    level = logging.ERROR if args.quiet else logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"lvuq: error: {exc}", file=sys.stderr)
        return 2
    except LvuqError as exc:
        print(f"lvuq: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("lvuq: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `lvuq query ... | head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # the file system said no: full, read-only, a folder deleted under the run
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lvuq: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


def run() -> None:
    """Console-script entry point; the process ends without Python's module teardown (0.3 s of CPU with
    dask, zarr and scipy loaded), its output flushed (:func:`lvuq.sweep.workerstart.exit_at_once`)."""
    from lvuq.sweep.workerstart import exit_at_once

    exit_at_once(main())


if __name__ == "__main__":
    run()
