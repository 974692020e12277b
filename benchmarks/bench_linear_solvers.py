"""Compare the linear solvers of lvuq.mechanics on the LV problem; prints JSON.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_linear_solvers.py [MESH] [--element P1]

MESH defaults to meshes/lv-medium.msh (LDRB fibers, SPEC 1.2 boundary
conditions: ENDO pressure 2 kPa, BASE spring 1 kPa/cm + z clamped, Model A
mean material); without it, a sphere-octant shell of similar size. For each
solver: a cold solve (new solver object, load stepping from zero), a warm
solve of a neighbouring sample (+-10% parameters) from the first solution,
once with the kept solver object (a worker solving many samples) and once
with a new one; plus the raw cost of one system (factor / setup, solve,
Krylov iterations) and of the assembly.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, Robin, make_linear_solver, solve

ROOT = Path(__file__).resolve().parents[1]


def lv_problem(path: Path, material: Guccione, element: str, fibers=None):
    from lvuq.fem.mesh import read_mesh

    mesh = read_mesh(path)
    if fibers is None:
        try:
            from lvuq.fibers.ldrb import ldrb

            fib = ldrb(mesh)
            fibers = (fib.f, fib.s, fib.n)
        except ImportError:
            fibers = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    bcs = [Dirichlet("BASE", (2,)), Robin("BASE", 1.0), Pressure("ENDO", 2.0)]
    return MechanicsProblem(mesh, material, fibers, element, bcs), fibers


def sphere_problem(material: Guccione, element: str, fibers=None):
    from lvuq.fem.generate import sphere_octant

    mesh = sphere_octant(30, 8, 1.0, 1.5)
    fibers = fibers or ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    bcs = [Dirichlet("X0", (0,)), Dirichlet("Y0", (1,)), Dirichlet("Z0", (2,)), Pressure("INNER", 2.0), Robin("OUTER", 1.0)]
    return MechanicsProblem(mesh, material, fibers, element, bcs), fibers


def best_of(f, n=5):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def summary(sol):
    return {
        "converged": sol.converged,
        "wall_time": round(sol.wall_time, 3),
        "assembly_time": round(sol.assembly_time, 3),
        "linear_time": round(sol.linear_time, 3),
        "newton_iterations": sol.newton_iterations,
        "load_factors": [round(x, 4) for x in sol.load_factors],
        "total_iterations": sol.total_iterations,
        "factorizations": sol.linear_stats["factorizations"],
        "krylov_iterations": sol.linear_stats["krylov_iterations"],
        "warm_start": sol.warm_start,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mesh", nargs="?", default=str(ROOT / "meshes" / "lv-medium.msh"))
    parser.add_argument("--element", default="P1")
    parser.add_argument("--solvers", default="amg,lu-reuse,lu")
    parser.add_argument("--load-steps", type=int, default=10)
    args = parser.parse_args(argv)

    base = Guccione.model_a_mean()
    near = Guccione(C=base.C * 1.1, K=base.K * 0.9, bff=base.bff * 1.1, bxx=base.bxx * 0.95, bfx=base.bfx * 0.9)
    if Path(args.mesh).exists():
        t0 = time.perf_counter()
        pb, fibers = lv_problem(Path(args.mesh), base, args.element)
        setup = time.perf_counter() - t0
        pb_near, _ = lv_problem(Path(args.mesh), near, args.element, fibers)
        case = f"lv:{Path(args.mesh).name}"
    else:
        t0 = time.perf_counter()
        pb, fibers = sphere_problem(base, args.element)
        setup = time.perf_counter() - t0
        pb_near, _ = sphere_problem(near, args.element, fibers)
        case = "sphere_octant(30, 8)"

    out = {
        "case": case,
        "element": args.element,
        "n_vertices": pb.mesh.n_vertices,
        "n_cells": pb.mesh.n_cells,
        "n_dofs": pb.n_dofs,
        "n_free": int(pb.free.size),
        "python": platform.python_version(),
        "problem_setup_s": round(setup, 3),
        "solvers": {},
    }
    u_ref = None
    for name in args.solvers.split(","):
        solver = make_linear_solver(name)
        cold = solve(pb, load_steps=args.load_steps, linear_solver=solver)
        warm_kept = solve(pb_near, u0=cold.u, linear_solver=solver)
        warm_new = solve(pb_near, u0=cold.u, linear_solver=name)
        u_ref = cold.u if u_ref is None else u_ref
        # one system: the tangent at the loaded state
        A = pb.jacobian(cold.u, 1.0, pb.free)
        b = -pb.residual(pb.apply_dirichlet(np.zeros(pb.n_dofs), 1.0), 1.0)[pb.free]
        fresh = make_linear_solver(name)
        fresh.bind(pb)
        t0 = time.perf_counter()
        x = fresh.solve(A, b, 1e-8)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        fresh.solve(A, b, 1e-8)
        again = time.perf_counter() - t0
        out["solvers"][name] = {
            "cold": summary(cold),
            "warm_kept_solver": summary(warm_kept),
            "warm_new_solver": summary(warm_new),
            "max_abs_diff_u_vs_first_solver": float(np.abs(cold.u - u_ref).max()),
            "one_system": {
                "first_solve_s (factor/setup + solve)": round(first, 4),
                "repeat_solve_s (reuse)": round(again, 4),
                "relative_residual": float(np.linalg.norm(A @ x - b) / np.linalg.norm(b)),
                "krylov_iterations": fresh.stats["krylov_iterations"],
            },
        }
    u = u_ref
    out["assembly"] = {
        "jacobian_free_block_s": round(best_of(lambda: pb.jacobian(u, 1.0, pb.free)), 4),
        "residual_s": round(best_of(lambda: pb.residual(u, 1.0)), 4),
    }
    try:
        import pymetis  # noqa: F401

        out["ordering"] = "metis nested dissection (pymetis)"
    except ImportError:
        out["ordering"] = "SuperLU MMD_AT_PLUS_A (pymetis not installed)"
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
