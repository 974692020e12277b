"""The linear solvers of lvuq.mechanics per element and mesh size, measured side by side; prints JSON.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_linear_solvers.py
        [--cases lv-coarse:P1,lv-medium:P1,...] [--solvers pardiso-sym,pardiso-reuse,...] [--repeat 2]

Cases (default: all of them): the LV meshes ``lv-coarse``, ``lv-medium``,
``lv-fine`` with P1 and ``lv-coarse``, ``lv-medium`` with P2 (LDRB fibers,
The LV boundary conditions: ENDO pressure 2 kPa, BASE spring 1 kPa/cm + z
clamped, Model A mean material, 4 initial load steps as
:class:`lvuq.lv.model.LVForwardMap`), and ``beam:P2``, the Land et al.
problem 1 beam (K = 1000 kPa, 10 load steps) on the unstructured gmsh mesh of
``benchmarks/bench_skfem_beam.py`` (20,121 dofs). Each case runs in its own
process; the solvers of a case take turns (round robin, ``--repeat``
rounds, best time kept) so that they see the same machine load. Per solver:

- ``cold``: a new solver object, load stepping from zero (the first solve of a worker);
- ``warm_kept``: a neighbouring sample (+-10% parameters) from the cold
  solution with the same solver object (its analysis and factors kept, as a
  worker solving many samples does);
- ``warm_new``: the same with a new solver object;
- ``one_system``: the tangent at full load: the first solve (ordering /
  analysis + factorisation or AMG setup + solve), a refactorisation of the
  same pattern (``factor_s``, direct solvers; for ``pardiso-sym`` the
  Cholesky factorisation of the symmetric part) and a substitution with the
  factors kept, best of 3.

``--factorizations``: only the tangent at full load, factorised by SuperLU
(METIS), PARDISO LU and PARDISO Cholesky of the symmetric part (best of 3),
with PARDISO's factor nonzeros and flops; and, where scikit-sparse is
installed (it is not a dependency of lvuq), CHOLMOD's Cholesky of the
symmetric part, a vendor-neutral direct solver to compare with MKL on AMD CPUs.

Solvers (see :mod:`lvuq.mechanics.linsolve`): ``pardiso-sym`` (GMRES on
kept PARDISO Cholesky factors of the tangent's symmetric part),
``pardiso-reuse`` and ``pardiso`` (MKL PARDISO LU, analysis once per
pattern; with / without GMRES on kept factors), ``lu-reuse`` and ``lu`` (SuperLU on a METIS ordering),
``amg`` (pyamg smoothed aggregation + GMRES). ``lu`` and ``amg`` are left out
of the largest cases unless named in ``--solvers`` (minutes per solve).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASES = ["lv-coarse:P1", "lv-medium:P1", "lv-fine:P1", "lv-coarse:P2", "lv-medium:P2", "beam:P2"]
SOLVERS = ["pardiso-sym", "pardiso-sym-single", "pardiso-reuse", "pardiso", "lu-reuse", "lu", "amg"]
SLOW = {"lv-fine:P1": {"lu", "pardiso"}, "lv-coarse:P2": {"lu", "amg"}, "lv-medium:P2": {"lu", "amg", "pardiso"},
        "beam:P2": {"lu", "amg"}}


def lv_problem(path: Path, material, element: str, fibers=None):
    """The LV problem on a mesh file; returns (problem, fibers)."""
    from lvuq.fem.mesh import read_mesh
    from lvuq.fibers.ldrb import ldrb
    from lvuq.mechanics import Dirichlet, MechanicsProblem, Pressure, Robin

    mesh = read_mesh(path)
    if fibers is None:
        fib = ldrb(mesh)
        fibers = (fib.f, fib.s, fib.n)
    bcs = [Dirichlet("BASE", (2,)), Robin("BASE", 1.0), Pressure("ENDO", 2.0)]
    return MechanicsProblem(mesh, material, fibers, element, bcs), fibers


def beam_problem(material, mesh=None):
    """Land et al. problem 1 on the unstructured gmsh beam (size 0.25); returns (problem, mesh)."""
    from lvuq.fem.testmeshes import gmsh_box
    from lvuq.mechanics import Dirichlet, MechanicsProblem, Pressure

    mesh = mesh or gmsh_box(0.25)
    axes = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    return MechanicsProblem(mesh, material, axes, "P2", [Dirichlet("LEFT"), Pressure("BOTTOM", 0.004)]), mesh


def summary(sol) -> dict:
    return {
        "converged": sol.converged,
        "wall_time": round(sol.wall_time, 3),
        "assembly_time": round(sol.assembly_time, 3),
        "linear_time": round(sol.linear_time, 3),
        "newton_iterations": sol.newton_iterations,
        "total_iterations": sol.total_iterations,
        "factorizations": sol.linear_stats["factorizations"],
        "krylov_iterations": sol.linear_stats["krylov_iterations"],
    }


def _best(old: dict | None, new: dict) -> dict:
    return new if old is None or (new["converged"], -new["wall_time"]) > (old["converged"], -old["wall_time"]) else old


def one_system(name: str, problem, u) -> dict:
    from lvuq.mechanics import make_linear_solver

    A = problem.jacobian(u, 1.0, problem.free)
    b = -problem.residual(problem.apply_dirichlet(np.zeros(problem.n_dofs), 1.0), 1.0)[problem.free]
    solver = make_linear_solver(name)
    solver.bind(problem)
    t0 = time.perf_counter()
    x = solver.solve(A, b, 1e-8)
    first = time.perf_counter() - t0
    out = {"first_solve_s": round(first, 4), "relative_residual": float(np.linalg.norm(A @ x - b) / np.linalg.norm(b))}
    if hasattr(solver, "_factor_of"):  # best of 3: a refactorisation of the same pattern, a substitution
        times = {"factor_s": [], "substitution_s": []}
        for _ in range(3):
            t0 = time.perf_counter()
            factor = solver._factor_of(A)
            times["factor_s"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            factor.solve(b)
            times["substitution_s"].append(time.perf_counter() - t0)
        out.update({k: round(min(v), 4) for k, v in times.items()})
    else:
        t0 = time.perf_counter()
        solver.solve(A, b, 1e-8)
        out["repeat_solve_s"] = round(time.perf_counter() - t0, 4)
        out["krylov_iterations"] = solver.stats["krylov_iterations"]
    return out


def factorizations(problem, u, repeat: int) -> dict:
    """Best-of-``repeat`` factorisation and substitution times of the tangent at ``u`` per backend, and PARDISO's flops."""
    from lvuq.mechanics import pardiso
    from lvuq.mechanics.linsolve import _Factor, nested_dissection

    A = problem.jacobian(u, 1.0, problem.free).tocsr()
    A.sort_indices()
    b = -problem.residual(problem.apply_dirichlet(np.zeros(problem.n_dofs), 1.0), 1.0)[problem.free]
    perm = nested_dissection(A)
    out = {"free_dofs": int(A.shape[0]), "nnz": int(A.nnz)}
    backends = {"superlu_metis": lambda M: _Factor(M, perm)}
    if pardiso.available():
        sym = pardiso.SymmetricPart(A)
        handles = {}
        for name, mtype in (("pardiso_lu", 1), ("pardiso_cholesky_sym", 2)):
            h = handles[name] = pardiso.Pardiso(mtype)
            h.iparm[17] = h.iparm[18] = -1  # report factor nonzeros and Mflop
        backends["pardiso_lu"] = lambda M: (handles["pardiso_lu"].factor(M), handles["pardiso_lu"])[1]
        backends["pardiso_cholesky_sym"] = lambda M: (handles["pardiso_cholesky_sym"].factor(sym(M)),
                                                       handles["pardiso_cholesky_sym"])[1]
    cholmod = _cholmod(A)
    if cholmod is not None:
        backends["cholmod_sym"] = cholmod
    for name, make in backends.items():
        best_f = best_s = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            f = make(A)
            best_f = min(best_f, time.perf_counter() - t0)
            t0 = time.perf_counter()
            f.solve(b)
            best_s = min(best_s, time.perf_counter() - t0)
        rec = {"factor_s": round(best_f, 4), "substitution_s": round(best_s, 4)}
        if name.startswith("pardiso"):
            rec.update(factor_nnz=int(f.iparm[17]), factor_gflop=round(int(f.iparm[18]) / 1e3, 2))
        elif name == "cholmod_sym":
            rec["factor_nnz"] = int(f.L().nnz)
        else:
            rec["factor_nnz"] = int(f.lu.L.nnz + f.lu.U.nnz)
        out[name] = rec
    return out


def _cholmod(A):
    """CHOLMOD (SuiteSparse, through scikit-sparse when installed) on the symmetric part of ``A``: a
    vendor-neutral Cholesky beside PARDISO's. The analysis (its own fill-reducing ordering) is done once,
    as PARDISO's is; the timed call refactors numerically. None when scikit-sparse is not installed."""
    try:
        from sksparse.cholmod import analyze
    except ImportError:
        return None
    sym = ((A + A.T) * 0.5).tocsc()
    factor = analyze(sym)

    class Factored:
        def solve(self, b):
            return factor(b)

        def L(self):
            return factor.L()

    def make(M):
        factor.cholesky_inplace(((M + M.T) * 0.5).tocsc())
        return Factored()

    return make


def run_case(case: str, solvers: list[str], repeat: int, factor_only: bool = False) -> dict:
    from lvuq.mechanics import Guccione, solve

    mesh, element = case.split(":")
    if mesh == "beam":
        base = Guccione(C=2.0, K=1000.0, bff=8.0, bxx=2.0, bfx=4.0)
        near = Guccione(C=2.2, K=900.0, bff=8.8, bxx=1.9, bfx=3.6)
        pb, m = beam_problem(base)
        pb_near, _ = beam_problem(near, m)
        load_steps = 10
    else:
        base = Guccione.model_a_mean()
        near = Guccione(C=base.C * 1.1, K=base.K * 0.9, bff=base.bff * 1.1, bxx=base.bxx * 0.95, bfx=base.bfx * 0.9)
        pb, fibers = lv_problem(ROOT / "meshes" / f"{mesh}.msh", base, element)
        pb_near, _ = lv_problem(ROOT / "meshes" / f"{mesh}.msh", near, element, fibers)
        load_steps = 4
    out = {"case": case, "n_vertices": pb.mesh.n_vertices, "n_cells": pb.mesh.n_cells, "n_dofs": pb.n_dofs,
           "load_steps": load_steps, "solvers": {}}
    from lvuq.mechanics import make_linear_solver

    if factor_only:
        sol = solve(pb, load_steps=load_steps, linear_solver=make_linear_solver("auto"))
        out["factorizations_at_full_load"] = factorizations(pb, sol.u, max(repeat, 3))
        return out

    best: dict[str, dict] = {name: {} for name in solvers}
    u_ref = None
    for _ in range(repeat):
        for name in solvers:
            solver = make_linear_solver(name)
            cold = solve(pb, load_steps=load_steps, linear_solver=solver)
            warm_kept = solve(pb_near, u0=cold.u, linear_solver=solver)
            warm_new = solve(pb_near, u0=cold.u, linear_solver=make_linear_solver(name))
            rec = best[name]
            rec["cold"] = _best(rec.get("cold"), summary(cold))
            rec["warm_kept"] = _best(rec.get("warm_kept"), summary(warm_kept))
            rec["warm_new"] = _best(rec.get("warm_new"), summary(warm_new))
            if cold.converged:
                if u_ref is None:
                    u_ref = cold.u
                rec["max_abs_diff_u"] = float(np.abs(cold.u - u_ref).max())
                rec["one_system"] = one_system(name, pb, cold.u)
    out["solvers"] = best
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--solvers", default=None, help=f"comma-separated, default {','.join(SOLVERS)} (fewer on large cases)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--factorizations", action="store_true",
                    help="only one-system factorisation / substitution times per backend (best of max(repeat, 3)) and flops")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.solvers.split(","), args.repeat, args.factorizations)))
        return 0
    from lvuq.mechanics import pardiso

    results = []
    for case in args.cases.split(","):
        names = args.solvers.split(",") if args.solvers else [s for s in SOLVERS if s not in SLOW.get(case, ())]
        if not pardiso.available():
            names = [s for s in names if not s.startswith("pardiso")]
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, __file__, "--case", case, "--solvers", ",".join(names),
                               "--repeat", str(args.repeat)] + (["--factorizations"] if args.factorizations else []),
                              capture_output=True, text=True)
        if proc.returncode != 0:
            results.append({"case": case, "error": proc.stderr.strip().splitlines()[-3:]})
        else:
            results.append(json.loads(proc.stdout))
        results[-1]["case_seconds"] = round(time.perf_counter() - t0, 1)
        print(json.dumps(results[-1]), file=sys.stderr, flush=True)  # progress: each case as it ends
    try:
        import pymetis  # noqa: F401

        ordering = "metis nested dissection (pymetis)"
    except ImportError:
        ordering = "SuperLU MMD_AT_PLUS_A (pymetis not installed)"
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from machine import machine_info

    json.dump({"python": platform.python_version(), "machine": machine_info(), "superlu_ordering": ordering,
               "pardiso": pardiso.available(), "cases": results}, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
