"""The ``lvuq`` command: one handler per subcommand.

Data (JSON, CSV, Markdown) goes to stdout, progress and logs to stderr.
Exit codes: 0 success, 2 bad input (one line on stderr), 1 anything else.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Sequence

from lvuq.errors import InputError, LvuqError

__all__ = ["main", "run"]

log = logging.getLogger("lvuq")


def _print_json(obj) -> None:
    json.dump(obj, sys.stdout, indent=2, allow_nan=True)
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
        written = geometry.generate_shipped_meshes(Path(args.out), resolutions=args.resolution)
        _print_json(written)
        return 0
    if args.mesh_command == "info":
        _print_json(geometry.mesh_info(Path(args.mesh)))
        return 0
    raise InputError("lvuq mesh: give a subcommand: generate or info")


# ----------------------------------------------------------------------- run
def _cmd_run(args) -> int:
    from lvuq.sweep.runner import run_study_cli

    return run_study_cli(args)


def _cmd_status(args) -> int:
    from lvuq.sweep.query import status_cli

    return status_cli(args)


def _cmd_query(args) -> int:
    from lvuq.sweep.query import query_cli

    return query_cli(args)


# ------------------------------------------------------------ analyze/report
def _cmd_analyze(args) -> int:
    from lvuq.uq.analysis import analyze_cli

    return analyze_cli(args)


def _cmd_report(args) -> int:
    from lvuq.uq.report import report_cli

    return report_cli(args)


# ------------------------------------------------------------------------ kl
def _cmd_kl(args) -> int:
    from lvuq.fibers.kl_cli import kl_cli

    return kl_cli(args)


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lvuq", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging on stderr")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("solve", help="one forward FE solve from a problem file; prints a JSON summary")
    s.add_argument("problem", help="problem file (TOML)")
    s.set_defaults(func=_cmd_solve)

    m = sub.add_parser("mesh", help="generate the bundled LV meshes or print a mesh's reference QoIs")
    msub = m.add_subparsers(dest="mesh_command", metavar="MESHCOMMAND")
    g = msub.add_parser("generate", help="regenerate the idealised LV meshes")
    g.add_argument("--out", default="meshes", help="output folder (default: meshes)")
    g.add_argument("--resolution", action="append", default=None,
                   help="resolution name (repeatable; default: all)")
    i = msub.add_parser("info", help="size, groups and reference QoIs of a mesh (JSON)")
    i.add_argument("mesh")
    m.set_defaults(func=_cmd_mesh)

    r = sub.add_parser("run", help="run or resume a study (Dask, Zarr store)")
    r.add_argument("study", help="study file (TOML)")
    r.add_argument("--store", default=None, help="Zarr store path (default: next to the study file, lvuq-store.zarr)")
    r.add_argument("--workers", type=int, default=2, help="local cluster worker processes (default 2)")
    r.add_argument("--threads-per-worker", type=int, default=1)
    r.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    r.add_argument("--scheduler-file", default=None, help="scheduler file of an existing Dask cluster")
    r.add_argument("--cluster", default="local", help="local (default) or slurm")
    r.add_argument("--cluster-config", default=None,
                   help="TOML with cluster options: [slurm], [security] (TLS credentials), [dashboard]")
    r.add_argument("--dashboard-address", default=None, metavar="HOST:PORT",
                   help="expose the dashboard of a cluster lvuq starts here, e.g. 0.0.0.0:8787 "
                        "(default: loopback, any free port)")
    r.add_argument("--retry-failed", action="store_true", help="rerun samples recorded as failed")
    r.add_argument("--no-analysis", action="store_true", help="skip the analysis and report after the samples")
    r.add_argument("--dry-run", action="store_true", help="list the samples that would run, solve nothing")
    r.add_argument("--report-dir", default=None, help="where the report goes (default: <store>/../report-<study>)")
    r.set_defaults(func=_cmd_run)

    st = sub.add_parser("status", help="counts per status and role")
    st.add_argument("--store", required=True)
    st.add_argument("--study", default=None)
    st.add_argument("--format", choices=["text", "json"], default="text")
    st.set_defaults(func=_cmd_status)

    q = sub.add_parser("query", help="one row per sample (CSV or JSON)")
    q.add_argument("--store", required=True)
    q.add_argument("--study", required=True)
    q.add_argument("--format", choices=["csv", "json"], default="csv")
    q.add_argument("--role", default=None, help="only this role")
    q.add_argument("--status", default=None, help="only this status")
    q.set_defaults(func=_cmd_query)

    a = sub.add_parser("analyze", help="PCE, model selection, statistics, Sobol indices, QMC check")
    a.add_argument("--store", required=True)
    a.add_argument("--study", required=True)
    a.add_argument("--format", choices=["json", "markdown"], default="json")
    a.add_argument("--sparse", choices=["none", "lars", "omp"], default="none",
                   help="also fit a sparse PCE (LARS or OMP) and report it")
    a.set_defaults(func=_cmd_analyze)

    rp = sub.add_parser("report", help="write a Markdown report with tables and figures")
    rp.add_argument("--store", required=True)
    rp.add_argument("--study", required=True)
    rp.add_argument("--out", default=None, help="output folder (default: report-<study> next to the store)")
    rp.set_defaults(func=_cmd_report)

    k = sub.add_parser("kl", help="Karhunen-Loeve basis of a random fiber-angle field on a mesh")
    k.add_argument("mesh")
    k.add_argument("--sigma", type=float, required=True, help="field std (rad)")
    k.add_argument("--length", type=float, required=True, help="correlation length (cm)")
    k.add_argument("--format", choices=["json"], default="json")
    k.add_argument("--tol", type=float, default=None, help="pivoted-Cholesky relative residual tolerance")
    k.add_argument("--vtu", default=None, help="write sample fiber fields to this VTU")
    k.add_argument("--png", default=None, help="write a picture of sample epicardial fibers")
    k.add_argument("--png-lengths", type=float, nargs="+", default=None, metavar="L",
                   help="correlation lengths (cm) side by side in --png (default: --length)")
    k.add_argument("--samples", type=int, default=3, help="number of sample fields for --vtu/--png")
    k.add_argument("--seed", type=int, default=0)
    k.set_defaults(func=_cmd_kl)

    c = sub.add_parser("cluster", help="inspect a cluster file (e.g. the SLURM job script) without starting jobs")
    csub = c.add_subparsers(dest="cluster_command", metavar="CLUSTERCOMMAND")
    js = csub.add_parser("job-script", help="print the SLURM job script --cluster slurm would submit (submits nothing)")
    js.add_argument("--cluster-config", required=True, help="cluster file with a [slurm] table")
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
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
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
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    run()
