"""Nominal LV solve on each shipped mesh, P1 and P2, cold and warm; prints JSON.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_solve.py [--meshes coarse,medium,fine]
        [--elements P1,P2] [--repeat 3]

Each (mesh, element) case runs in its own process (one thread) so that its
peak memory (ru_maxrss) is its own. Per case:

- ``setup``: reading the mesh, LV geometry, FE space (sparsity pattern), s;
- ``cold``: the nominal sample (Model A means, 2 kPa) from zero displacement
  with load stepping, on a fresh forward map (first solve of a worker);
- ``cold_repeat``: the same solve again on the same forward map (linear
  solver state kept, as in a sweep), best of ``--repeat``;
- ``warm``: a neighbouring sample (C, bff, alpha_endo changed by about 5%)
  started from the nominal solution at full pressure, best of ``--repeat``;

each with the wall time, Newton iterations per load step, the share of time
in assembly and in linear solves. Targets (SPEC / issue 2): the paper-size
P1 solve (lv-medium) at most 3 s cold and 1 s warm.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _record(res) -> dict:
    sol = res.solution
    return {
        "converged": res.converged,
        "wall_time": round(res.wall_time, 4),
        "load_factors": [round(x, 4) for x in sol.load_factors],
        "newton_iterations_per_step": sol.newton_iterations,
        "total_newton_iterations": sol.total_iterations,
        "assembly_share": round(sol.assembly_time / sol.wall_time, 3),
        "linear_share": round(sol.linear_time / sol.wall_time, 3),
        "qoi": res.qoi,
    }


def run_case(mesh: str, element: str, repeat: int) -> dict:
    import time

    from lvuq.lv.model import LVForwardMap, model_a_means

    t0 = time.perf_counter()
    fm = LVForwardMap(ROOT / "meshes" / f"lv-{mesh}.msh", element=element)
    setup = time.perf_counter() - t0
    p = model_a_means()
    cold = fm.solve(p)
    again = min((fm.solve(p) for _ in range(repeat)), key=lambda r: r.wall_time)
    neighbour = dict(p, C=1.15, bff=6.9, alpha_endo=52.5)
    warm = min((fm.solve(neighbour, initial_guess=cold.displacement) for _ in range(repeat)),
               key=lambda r: r.wall_time)
    return {
        "mesh": mesh, "element": element, "n_vertices": fm.n_vertices, "n_cells": fm.mesh.n_cells,
        "n_dofs": fm.n_dofs, "linear_solver": fm.linear_solver.name, "setup_time": round(setup, 4),
        "cold": _record(cold), "cold_repeat": _record(again), "warm": _record(warm),
        "peak_memory_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default="coarse,medium,fine")
    ap.add_argument("--elements", default="P1,P2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--case", nargs=2, metavar=("MESH", "ELEMENT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case[0], args.case[1], args.repeat)))
        return
    cases = []
    for mesh in args.meshes.split(","):
        for element in args.elements.split(","):
            if element == "P2" and mesh == "fine" and "fine" not in args.meshes.split(",")[:1]:
                # P2 on the fine mesh: ~370k dofs, several minutes; only when asked for alone
                cases.append({"mesh": mesh, "element": element, "skipped": "run with --meshes fine --elements P2"})
                continue
            out = subprocess.run([sys.executable, __file__, "--case", mesh, element, "--repeat", str(args.repeat)],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                cases.append({"mesh": mesh, "element": element, "error": out.stderr.strip().splitlines()[-1:]})
            else:
                cases.append(json.loads(out.stdout))
    print(json.dumps({"machine": platform.machine(), "python": platform.python_version(),
                      "cases": cases}, indent=1))


if __name__ == "__main__":
    main()
