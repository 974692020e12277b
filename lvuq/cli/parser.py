"""The ``lvuq`` argument parser: every subcommand, its options and its handler (the CLI reference of the
docs is generated from :func:`build_parser`)."""

from __future__ import annotations

import argparse

from lvuq import __version__
from lvuq.cli.common import CLUSTERS, DEFAULT_STORE, EXIT_CODES, INIT_KINDS, RESOLUTIONS, ROLES, STATUSES
from lvuq.cli.stores import cmd_analyze, cmd_compact, cmd_query, cmd_report, cmd_status, cmd_store
from lvuq.cli.studies import cmd_calibrate, cmd_findings, cmd_init, cmd_run
from lvuq.cli.tools import cmd_cluster, cmd_kl, cmd_mesh, cmd_shape, cmd_solve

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


def _cluster_options(p, what: str) -> None:
    """Where a command's tasks run. None of them given: the kept local cluster (``lvuq cluster start``) when
    one runs, else a new local one (the defaults in the help texts)."""
    p.add_argument("--workers", type=int, default=None, help=f"local cluster worker processes{what} (default 2)")
    p.add_argument("--threads-per-worker", type=int, default=None, help="threads per local worker (default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of an existing Dask scheduler")
    p.add_argument("--scheduler-file", default=None, metavar="FILE", help="scheduler file of an existing Dask cluster")
    p.add_argument("--cluster", default=None, choices=CLUSTERS,
                   help="the cluster lvuq starts (default: the kept local cluster if one runs, else a new local one)")
    p.add_argument("--cluster-config", default=None, metavar="FILE",
                   help="TOML with cluster options: [slurm], [security] (TLS credentials), [dashboard], [local]")
    p.add_argument("--dashboard-address", default=None, metavar="HOST:PORT",
                   help="expose the dashboard of a cluster lvuq starts here, e.g. 0.0.0.0:8787 "
                        "(default: loopback, any free port)")


def build_parser() -> argparse.ArgumentParser:
    """The ``lvuq`` argument parser (the CLI reference of the docs is generated from it)."""
    p = argparse.ArgumentParser(prog="lvuq", description=DESCRIPTION, epilog=_epilog(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"lvuq {__version__}")
    _common(p, top=True)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def command(name: str, help: str, description: str | None = None, under=sub) -> argparse.ArgumentParser:
        """A subcommand (of ``lvuq``, or ``under`` another's subparsers) with -v / -q; its description
        defaults to its help as a sentence."""
        c = under.add_parser(name, help=help, description=description or help[:1].upper() + help[1:] + ".")
        _common(c)
        return c

    n = command("init", "write a commented study file to start from")
    n.add_argument("kind", choices=INIT_KINDS, help="model-a, model-b (LV studies, with the coarse mesh "
                   "written beside the file), ishigami (an analytic model), python, command (your own model, "
                   "with an example model file beside the study file)")
    n.add_argument("--out", default=None, metavar="FILE", help="the study file to write (default: KIND.toml)")
    n.add_argument("--force", action="store_true", help="overwrite an existing file")
    n.set_defaults(func=cmd_init)

    s = command("solve", "one forward FE solve from a problem file; prints a JSON summary")
    s.add_argument("problem", help="problem file (TOML)")
    s.set_defaults(func=cmd_solve)

    m = command("mesh", "generate the bundled LV meshes or print a mesh's reference QoIs")
    msub = m.add_subparsers(dest="mesh_command", metavar="MESHCOMMAND")
    g = command("generate", "write the idealised LV meshes (deterministic)",
                "Write the idealised LV meshes lv-<resolution>.msh (deterministic).", under=msub)
    g.add_argument("--out", required=True, metavar="FOLDER", help="output folder")
    g.add_argument("--resolution", action="append", default=None, choices=RESOLUTIONS,
                   help="resolution (repeatable; default: all)")
    g.add_argument("--layers", type=int, default=None, metavar="N",
                   help="N cell layers through the wall on the resolution's surface mesh: writes lv-<resolution>-lN.msh")
    i = command("info", "size, groups and reference QoIs of a mesh (JSON)", under=msub)
    i.add_argument("mesh")
    i.add_argument("--units", choices=["cm", "mm", "m"], default="cm", help="length unit of the mesh file")
    i.add_argument("--group", action="append", metavar="LVNAME=MESHNAME",
                   help="map an LV group to the mesh's group name or gmsh tag (repeatable)")
    m.set_defaults(func=cmd_mesh)

    sh = command("shape", "shape modes of a mesh from registered surfaces (for [model.shape])")
    shsub = sh.add_subparsers(dest="shape_command", metavar="SHAPECOMMAND")
    sm = command("modes", "PCA of registered surfaces, extended into the volume: a modes file",
                 "PCA of registered surfaces, extended into the volume: a modes file (.npz).", under=shsub)
    sm.add_argument("mesh", help="the template mesh (the study's mesh)")
    sm.add_argument("--from", dest="surfaces", nargs="+", required=True, metavar="SURFACE",
                    help="registered surface meshes: the template surface's vertices, in its order")
    sm.add_argument("--out", required=True, metavar="FILE", help="the modes file to write (.npz)")
    sm.add_argument("--modes", type=int, default=None, metavar="K", help="keep the K largest modes (default: all)")
    sm.add_argument("--units", choices=["cm", "mm", "m"], default="cm", help="length unit of the mesh and surfaces")
    ss = command("surface", "write the template surface whose vertex order registered surfaces need", under=shsub)
    ss.add_argument("mesh")
    ss.add_argument("--out", required=True, metavar="FILE",
                    help="surface file (any meshio format, e.g. .vtk, .vtu, .ply)")
    sh.set_defaults(func=cmd_shape)

    r = command("run", "run or resume a study (Dask, Zarr store); prints statistics and Sobol tables")
    r.add_argument("study", help="study file (TOML), scan file ([scan] table) or folder of study files")
    _store_option(r)
    _cluster_options(r, "")
    r.add_argument("--retry-failed", action="store_true", help="rerun samples recorded as failed")
    r.add_argument("--no-analysis", action="store_true", help="skip the analysis and report after the samples")
    r.add_argument("--dry-run", action="store_true", help="list the samples that would run and write nothing; "
                   "a python or command model is evaluated once, in this process, at the first of them")
    r.add_argument("--out", default=None, metavar="FOLDER",
                   help="the report's folder (default: report-<study> beside the store)")
    r.add_argument("--report-dir", dest="out", help=argparse.SUPPRESS)  # the earlier name of --out
    _take_over_options(r)
    r.set_defaults(func=cmd_run)

    st = command("status", "counts per status and role, and the runs of each study")
    _store_option(st)
    st.add_argument("--study", default=None, help="only this study (default: all)")
    st.add_argument("--format", choices=["text", "json"], default="text")
    st.set_defaults(func=cmd_status)

    cp = command("compact", "merge a study's per-sample chunk files into a few shards (crash-safe)")
    _store_option(cp)
    cp.add_argument("--study", default=None, help="only this study (default: all)")
    cp.add_argument("--force", action="store_true", help="even with samples recorded as running (no run active)")
    _take_over_options(cp)
    cp.set_defaults(func=cmd_compact)

    q = command("query", "one row per sample (CSV or JSON), or per step and walker of a calibration's chains")
    _store_option(q)
    q.add_argument("--study", default=None, help="the study (default: the store's only study)")
    q.add_argument("--calibration", default=None, metavar="NAME",
                   help="the chains of this calibration (input units) instead of a study's samples")
    q.add_argument("--format", choices=["csv", "json"], default="csv")
    q.add_argument("--role", default=None, choices=ROLES, help="only this role")
    q.add_argument("--status", default=None, choices=STATUSES, help="only this status")
    q.set_defaults(func=cmd_query)

    a = command("analyze", "PCE, model selection, statistics, Sobol indices, QMC check")
    _store_option(a)
    a.add_argument("--study", default=None, help="the study (default: the store's only study)")
    a.add_argument("--format", choices=["json", "markdown"], default="json")
    a.add_argument("--sparse", choices=["none", "lars", "omp"], default="none",
                   help="also fit a sparse PCE (LARS or OMP) and report it")
    a.set_defaults(func=cmd_analyze)

    rp = command("report", "write a Markdown report with tables and figures")
    _store_option(rp)
    rp.add_argument("--study", default=None, help="the study (default: the store's only study)")
    rp.add_argument("--out", default=None, metavar="FOLDER", help="output folder (default: report-<study> beside the store)")
    rp.set_defaults(func=cmd_report)

    so = command("store", "manage the studies of a store")
    ssub = so.add_subparsers(dest="store_command", metavar="STORECOMMAND")
    d = command("delete", "delete one study (asks first; refused while a run holds it)",
                "Delete one study from the store, leaving the others as they are. Asks first unless --yes; "
                "refused while a driver runs the study.", under=ssub)
    _store_option(d)
    d.add_argument("--study", required=True, help="the study to delete")
    d.add_argument("--yes", action="store_true", help="do not ask")
    so.set_defaults(func=cmd_store)

    cb = command("calibrate", "posterior of a stored study's inputs given observed QoIs (MCMC on its surrogates)")
    cb.add_argument("calibration", help="calibration file (TOML; its [calibration] table names the store and study)")
    cb.add_argument("--format", choices=["text", "json"], default="text")
    cb.add_argument("--out", default=None, metavar="FOLDER",
                    help="the report's folder (default: calibration-<name> beside the store)")
    cb.add_argument("--report-dir", dest="out", help=argparse.SUPPRESS)
    _cluster_options(cb, " of the posterior check")
    cb.set_defaults(func=cmd_calibrate)

    fd = command("findings", "docs/findings.md from the store: lvuq's results against the original study")
    _store_option(fd)
    fd.add_argument("--workflows", default="workflows", help="folder with scans/ and discretisation/ (default: workflows)")
    fd.add_argument("--out", default="docs/findings.md", metavar="FILE",
                    help="the document (default docs/findings.md; figures go to findings/ beside it)")
    fd.set_defaults(func=cmd_findings)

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
    k.set_defaults(func=cmd_kl)

    c = command("cluster", "a local cluster kept running between commands; the SLURM job script of a cluster file")
    csub = c.add_subparsers(dest="cluster_command", metavar="CLUSTERCOMMAND")
    ks = command("start", "start a local cluster that later commands use until it stops (in the background)",
                 "Start a local Dask cluster in the background, kept running between commands: lvuq run and "
                 "lvuq calibrate use it when they name no cluster themselves, and its workers keep what they "
                 "prepared (mesh, kernels, solver set-up) from one study to the next.", under=csub)
    ks.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ks.add_argument("--threads-per-worker", type=int, default=1, help="threads per worker (default 1)")
    ks.add_argument("--idle-timeout", default="1h", metavar="DURATION",
                    help="stop after this long without a task or a client, e.g. 30min, 8h, never (default 1h)")
    ks.add_argument("--cluster-config", default=None, metavar="FILE",
                    help="TOML with [local] security = true (TLS) and [dashboard] address")
    ks.add_argument("--dashboard-address", default=None, metavar="HOST:PORT",
                    help="expose its dashboard here, e.g. 0.0.0.0:8787 (default: loopback, any free port)")
    cs = command("status", "whether a kept local cluster runs: its address, workers, pid and log", under=csub)
    cs.add_argument("--format", choices=["text", "json"], default="text")
    command("stop", "stop the kept local cluster and its workers", under=csub)
    js = command("job-script", "print the SLURM job script --cluster slurm would submit (submits nothing)", under=csub)
    js.add_argument("--cluster-config", required=True, metavar="FILE", help="cluster file with a [slurm] table")
    js.add_argument("--dashboard-address", default=None, metavar="HOST:PORT", help="as for lvuq run")
    c.set_defaults(func=cmd_cluster)
    return p
