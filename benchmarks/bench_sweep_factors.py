"""A worker's share of a Model A sweep, in one process: CPU per sample with the linear solver's kept factors
(lvuq's policy) against fresh factors at every sample; prints JSON.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_sweep_factors.py [--mesh meshes/lv-medium.msh]
        [--samples 60] [--rounds 2] [--solvers pardiso-sym,pardiso-sym-single]

The study is ``bench_scaling.py``'s Model A at order 1 (``--samples``
collocation points, means moved by 0.1 std); the samples run in the
runner's near-first order, every second one (one of 2 workers' share),
through :func:`lvuq.sweep.models.evaluate` after the worker's warm-up, as a
worker runs them. ``kept``: the factors are refactored only when GMRES on
them costs more than a factorisation (``ReusedLU``'s balance); ``fresh``:
:meth:`~lvuq.mechanics.linsolve.ReusedLU.stale` before each sample, so its
first Newton update factors its own tangent. The two alternate ``--rounds``
times, each in a new process; CPU times of the solving thread. After the
``kept`` sweep, the same process times ``bench_solve.py``'s warm-neighbour
solve on the same forward map (best of 3): ``median_vs_warm_neighbour``,
measured in one process a moment apart, so that the host's drift does not
enter the ratio.

``--solvers A,B``: instead, the ``kept`` sweep with each of these linear
solvers (``LVUQ_LINEAR_SOLVER``), alternating ``--rounds`` times, and the
largest relative difference of their QoIs (``max_qoi_rel_diff``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def one(mode: str, mesh: Path, n: int) -> dict:
    import numpy as np

    from bench_scaling import study_file
    from lvuq.models import prepared
    from lvuq.sweep import models
    from lvuq.sweep.runner import near_first
    from lvuq.sweep.warmup import warm_up
    from lvuq.workflow.design import design_rows
    from lvuq.workflow.studyfile import load_study

    with tempfile.TemporaryDirectory() as tmp:
        study = load_study(study_file(Path(tmp), mesh, n, "sweep", shift=0.1))
        x = design_rows(study).x
        task = models.task_spec(study, Path(tmp) / "unused.zarr", len(x))
        models.clear_caches()
        warm_up(task)
        _, state = prepared(task)
        solver = state.forward_map.linear_solver
        cpu, updates, krylov, qois = [], [], [], []
        for i in near_first(np.arange(len(x)), x)[::2]:
            if mode == "fresh":
                solver.stale()
            k0 = solver.stats.get("krylov_iterations", 0)
            t0 = time.thread_time()
            ev = models.evaluate(task, list(x[i]))
            cpu.append(time.thread_time() - t0)
            updates.append(ev.newton_iterations)
            krylov.append(solver.stats.get("krylov_iterations", 0) - k0)
            qois.append([float(v) for v in ev.y])
        warm = warm_neighbour(state.forward_map) if mode == "kept" else None
    out = {"mode": mode, "samples": len(cpu), "median_cpu_s": round(float(np.median(cpu)), 4),
           "mean_cpu_s": round(float(np.mean(cpu)), 4), "newton_per_sample": round(float(np.mean(updates)), 2),
           "gmres_per_sample": round(float(np.mean(krylov)), 2), "solver": solver.name, "qois": qois}
    if warm is not None:
        out["warm_neighbour_cpu_s"] = round(warm, 4)
        out["median_vs_warm_neighbour"] = round(float(np.median(cpu)) / warm, 3)
    return out


def warm_neighbour(fm, repeat: int = 3) -> float:
    """``bench_solve.py``'s warm-neighbour solve on the sweep's forward map, right after the sweep, in the same
    process: the CPU time of the best of ``repeat`` solves of the neighbouring sample from the nominal solution."""
    from bench_solve import NEIGHBOURS, _nominal

    p = _nominal("guccione")
    u0 = fm.solve(p).displacement
    neighbour = dict(p, **NEIGHBOURS["guccione"], alpha_endo=p["alpha_endo"] + 2.5)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        res = fm.solve(neighbour, initial_guess=u0)
        if res.converged:
            best = min(best, time.thread_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "lv-medium.msh"))
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--solvers", default=None, metavar="A,B",
                    help="compare these linear solvers (kept factors) instead of kept against fresh factors")
    ap.add_argument("--mode", choices=["kept", "fresh"], help=argparse.SUPPRESS)  # one process's run
    args = ap.parse_args()
    if args.mode:
        print(json.dumps(one(args.mode, Path(args.mesh).resolve(), args.samples)))
        return
    import os

    import numpy as np

    from machine import machine_info

    pairs = ([("kept", s) for s in args.solvers.split(",")] if args.solvers else [("kept", None), ("fresh", None)])
    runs = []
    for _ in range(args.rounds):
        for mode, solver in pairs:
            env = dict(os.environ, **({"LVUQ_LINEAR_SOLVER": solver} if solver else {}))
            p = subprocess.run([sys.executable, __file__, "--mode", mode, "--mesh", args.mesh, "--samples",
                                str(args.samples)], capture_output=True, text=True, check=True, env=env)
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    out = {"machine": machine_info(), "runs": runs}
    if args.solvers:
        q = [np.asarray(r["qois"]) for r in runs[:len(pairs)]]
        out["max_qoi_rel_diff"] = float(max(np.max(np.abs(a - q[0]) / np.abs(q[0])) for a in q[1:]))
    for r in runs:
        r.pop("qois")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
