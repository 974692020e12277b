"""Handlers of the subcommands around a single model: ``lvuq solve``, ``lvuq mesh``, ``lvuq shape``, ``lvuq kl``,
``lvuq cluster``."""

from __future__ import annotations

import logging
import math
import sys
from pathlib import Path

from lvuq.cli.common import print_json
from lvuq.errors import InputError

def cmd_solve(args) -> int:
    from lvuq.problemfile import solve_problem_file

    summary = solve_problem_file(Path(args.problem))
    print_json(summary)
    return 0


def cmd_mesh(args) -> int:
    from lvuq.lv import geometry

    if args.mesh_command == "generate":
        written = geometry.generate_shipped_meshes(Path(args.out), resolutions=args.resolution, layers=args.layers)
        print_json(written)
        return 0
    if args.mesh_command == "info":
        groups = dict(_group_pair(g) for g in (args.group or []))
        print_json(geometry.mesh_info(Path(args.mesh), units=args.units, groups=groups or None))
        return 0
    raise InputError("lvuq mesh: give a subcommand: generate or info")


def _group_pair(text: str) -> tuple[str, str | int]:
    """``--group ENDO=endocardium`` or ``--group ENDO=6`` (a gmsh physical tag)."""
    name, sep, target = text.partition("=")
    if not sep or not name or not target:
        raise InputError(f"lvuq mesh info: --group = {text!r}: use LVNAME=MESHNAME or LVNAME=TAG")
    return name, int(target) if target.isdigit() else target


def cmd_shape(args) -> int:
    from lvuq.lv import shapepca

    if args.shape_command == "modes":
        print_json(shapepca.make_modes_file(args.mesh, args.surfaces, args.out, args.modes, args.units))
        return 0
    if args.shape_command == "surface":
        print_json(shapepca.write_template_surface(args.mesh, args.out))
        return 0
    raise InputError("lvuq shape: give a subcommand: modes or surface")


def _positive(option: str, value) -> float:
    if value is None or not math.isfinite(value) or value <= 0:
        raise InputError(f"lvuq kl: {option} = {value!r}: must be a positive number")
    return float(value)


def cmd_kl(args) -> int:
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
    print_json(doc)
    return 0


def cmd_cluster(args) -> int:
    if args.cluster_command == "job-script":
        from lvuq.sweep.clusters import job_script

        if not args.verbose:  # the scheduler built for the script is chatty at INFO
            import distributed  # noqa: F401 - configures its loggers on import

            logging.getLogger("distributed").setLevel(logging.WARNING)
        sys.stdout.write(job_script(args.cluster_config, dashboard_address=args.dashboard_address).rstrip("\n") + "\n")
        return 0
    if args.cluster_command in ("start", "status", "stop"):
        return _kept_cluster(args)
    raise InputError("lvuq cluster: give a subcommand: start, status, stop or job-script")


def _kept_cluster(args) -> int:
    """``lvuq cluster start`` / ``status`` / ``stop`` (:mod:`lvuq.workflow.keptcluster`)."""
    from lvuq.cli.common import say
    from lvuq.workflow import keptcluster

    if args.cluster_command == "status":
        doc = keptcluster.status()
        if getattr(args, "format", "text") == "json":
            print_json(doc)
        else:
            print(keptcluster.format_status(doc))
        return 0
    if args.cluster_command == "stop":
        gone = keptcluster.stop()
        say(args, f"lvuq cluster: stopped the kept cluster at {gone.address} (pid {gone.pid})" if gone
            else "lvuq cluster: no kept cluster is running")
        return 0
    from lvuq.sweep.clusters import check_options

    idle = keptcluster.parse_idle_timeout(args.idle_timeout)
    cfg = check_options(workers=args.workers, threads_per_worker=args.threads_per_worker,
                        cluster_config=args.cluster_config, dashboard_address=args.dashboard_address)
    state = keptcluster.start(workers=args.workers, threads_per_worker=args.threads_per_worker, idle_timeout=idle,
                              dashboard_address=args.dashboard_address or (cfg.dashboard if cfg else None),
                              local_security=bool(cfg and cfg.local_security))
    say(args, f"lvuq cluster: {state.workers} workers at {state.address}, kept running "
        + (f"until idle for {idle:.0f} s" if idle else "until lvuq cluster stop") + f"; log {state.log}")
    print_json(state.as_dict())
    return 0
