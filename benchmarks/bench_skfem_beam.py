"""Land et al. (2015) problem 1 on an unstructured P2 beam: lvuq against plain scikit-fem + SuperLU; prints JSON.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_skfem_beam.py [--size 0.25] [--skip-skfem]

The beam [0, 10] x [0, 1] x [0, 1] is meshed by gmsh (unstructured,
``--size 0.25``: 1,089 vertices, 3,646 tetrahedra, 20,121 P2 dofs); both codes
solve the same mesh, material and loads:

- Guccione law, C = 2 kPa, bf = 8, bt = 2, bfs = 4, K = 1000 kPa, fibers
  along x (the frame is the global one, so E_ff = E_xx etc.);
- clamped at x = 0; a follower pressure of 0.004 kPa on the bottom face
  z = 0 (residual term + p J F^-T N . v dA, N the outward normal);
- P2 tetrahedra, cell quadrature of degree 2 and facet quadrature of degree 4
  (as lvuq's defaults for P2).

The scikit-fem solve is written plainly as a user would: its own forms
(``BilinearForm`` / ``LinearForm`` with the consistent tangent derived by
hand), ``condense`` + ``solve`` (scipy's ``spsolve``, SuperLU) on every Newton
iteration, 10 equal load steps, Newton to a relative increment of 1e-8.
lvuq's is :func:`lvuq.mechanics.newton.solve` with ``load_steps=10`` and
the linear solver of :func:`lvuq.mechanics.choose_linear_solver` (or
``--linear-solver``). The JSON holds both wall times, Newton iterations,
tip deflections (the point (10, 0.5, 1)) and the time ratio.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

MATERIAL = {"C": 2.0, "K": 1000.0, "bff": 8.0, "bxx": 2.0, "bfx": 4.0}
PRESSURE = 0.004
TIP = (10.0, 0.5, 1.0)


def _mm(A, B):
    return np.einsum("ij...,jk...->ik...", A, B)


def _tr(A):
    return np.einsum("ij...->ji...", A)


def _ddot(A, B):
    return np.einsum("ij...,ij...->...", A, B)


def _inv_det(F):
    """Inverse and determinant of (3, 3, ...) arrays."""
    Fm = np.moveaxis(F, (0, 1), (-2, -1))
    return np.moveaxis(np.linalg.inv(Fm), (-2, -1), (0, 1)), np.linalg.det(Fm)


def skfem_solve(points: np.ndarray, cells: np.ndarray, load_steps: int = 10, tol: float = 1e-8, max_iter: int = 30):
    """Plain scikit-fem: forms, SuperLU, equal load steps, Newton. Returns (u at TIP, iterations per step, seconds)."""
    from skfem import Basis, BilinearForm, ElementTetP2, ElementVector, FacetBasis, LinearForm, MeshTet, asm, condense, solve
    from skfem.helpers import grad

    t0 = time.perf_counter()
    C, K = MATERIAL["C"], MATERIAL["K"]
    B = np.array([[MATERIAL["bff"], MATERIAL["bfx"], MATERIAL["bfx"]],
                  [MATERIAL["bfx"], MATERIAL["bxx"], MATERIAL["bxx"]],
                  [MATERIAL["bfx"], MATERIAL["bxx"], MATERIAL["bxx"]]])[:, :, None, None]
    I3 = np.eye(3)[:, :, None, None]

    mesh = MeshTet(points.T.copy(), cells.T.copy())
    element = ElementVector(ElementTetP2())
    basis = Basis(mesh, element, intorder=2)
    bottom = mesh.facets_satisfying(lambda x: np.abs(x[2]) < 1e-9, boundaries_only=True)
    fbasis = FacetBasis(mesh, element, facets=bottom, intorder=4)
    clamped = basis.get_dofs(lambda x: np.abs(x[0]) < 1e-9).all()

    # The kinematics and stresses are computed once per Newton iteration at
    # the quadrature points and passed to the forms, which scikit-fem calls
    # once per pair of local basis functions.
    def quadrature_state(field):
        F = field.grad + I3
        Finv, J = _inv_det(F)
        E = 0.5 * (_mm(_tr(F), F) - I3)
        a = 0.5 * C * np.exp(np.sum(B * E**2, axis=(0, 1)))
        dW = 2.0 * B * E
        Cinv = _mm(Finv, _tr(Finv))
        lnJ = np.log(J)
        S = a * dW + K * J * lnJ * Cinv
        # material tangent dS = Cm : dE, minor-symmetric
        d = np.eye(3)
        sym = (np.einsum("MN,JL->MJNL", d, d) + np.einsum("ML,JN->MJNL", d, d))[..., None, None]
        Cm = a * (np.einsum("MJ...,NL...->MJNL...", dW, dW) + B[:, :, None, None] * sym) + K * (
            (lnJ + 1.0) * J * np.einsum("MJ...,NL...->MJNL...", Cinv, Cinv)
            - J * lnJ * (np.einsum("MN...,LJ...->MJNL...", Cinv, Cinv) + np.einsum("ML...,NJ...->MJNL...", Cinv, Cinv)))
        # dP = A : dF,  A_iJkL = delta_ik S_JL + F_iM F_kN Cm_MJNL
        A = np.einsum("ik,JL...->iJkL...", d, S) + np.einsum("iM...,kN...,MJNL...->iJkL...", F, F, Cm, optimize=True)
        return {"P": _mm(F, S), "A": A}

    def facet_state(field):
        F = field.grad + I3
        Finv, J = _inv_det(F)
        return {"FinvT": _tr(Finv), "J": J}

    @LinearForm
    def internal(v, w):
        return _ddot(np.asarray(w["P"]), grad(v))

    @BilinearForm
    def tangent(du, v, w):
        return np.einsum("iJkL...,kL...,iJ...->...", np.asarray(w["A"]), grad(du), grad(v))

    @LinearForm
    def pressure(v, w):
        t = w["p"] * np.asarray(w["J"]) * np.einsum("ij...,j...->i...", np.asarray(w["FinvT"]), w.n)  # p J F^-T N
        return np.einsum("i...,i...->...", t, v)

    @BilinearForm
    def pressure_tangent(du, v, w):
        FinvT, J = np.asarray(w["FinvT"]), np.asarray(w["J"])
        dF = grad(du)
        dcof = J * (_ddot(FinvT, dF) * FinvT - _mm(_mm(FinvT, _tr(dF)), FinvT))  # d(J F^-T)
        t = w["p"] * np.einsum("ij...,j...->i...", dcof, w.n)
        return np.einsum("i...,i...->...", t, v)

    u = basis.zeros()
    iterations = []
    for step in range(1, load_steps + 1):
        p = PRESSURE * step / load_steps
        for it in range(1, max_iter + 1):
            cell, facet = quadrature_state(basis.interpolate(u)), facet_state(fbasis.interpolate(u))
            r = asm(internal, basis, **cell) + asm(pressure, fbasis, p=p, **facet)
            A = asm(tangent, basis, **cell) + asm(pressure_tangent, fbasis, p=p, **facet)
            du = solve(*condense(A, -r, D=clamped))
            u += du
            if np.linalg.norm(du) <= tol * max(np.linalg.norm(u), 1.0):
                break
        else:
            raise RuntimeError(f"scikit-fem Newton: no convergence at load step {step}")
        iterations.append(it)
    seconds = time.perf_counter() - t0
    tip_vertex = int(np.argmin(np.linalg.norm(points - np.array(TIP), axis=1)))
    if np.linalg.norm(points[tip_vertex] - np.array(TIP)) > 1e-9:
        raise RuntimeError(f"the tip {TIP} is not a mesh vertex")
    tip = u[basis.nodal_dofs[:, tip_vertex]]
    return tip, iterations, seconds


def lvuq_solve(mesh, load_steps: int = 10, linear_solver: str = "auto"):
    """lvuq on the same mesh. Returns (u at TIP, solution, problem, seconds incl. setup)."""
    from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, make_linear_solver, solve

    t0 = time.perf_counter()
    axes = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    problem = MechanicsProblem(mesh, Guccione(**MATERIAL), axes, "P2", [Dirichlet("LEFT"), Pressure("BOTTOM", PRESSURE)])
    solver = make_linear_solver(linear_solver, element="P2", n_dofs=problem.n_dofs)
    sol = solve(problem, load_steps=load_steps, linear_solver=solver)
    seconds = time.perf_counter() - t0
    tip = problem.probe(sol.u, [TIP])[0]
    return tip, sol, problem, seconds


def solver_name(name: str, n_dofs: int) -> str:
    from lvuq.mechanics import choose_linear_solver

    return choose_linear_solver("P2", n_dofs) if name == "auto" else name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.25, help="gmsh target edge length (cm)")
    ap.add_argument("--load-steps", type=int, default=10)
    ap.add_argument("--linear-solver", default="auto", help="lvuq's linear solver (default: choose_linear_solver)")
    ap.add_argument("--skip-skfem", action="store_true", help="only lvuq (for quick checks)")
    args = ap.parse_args(argv)

    from lvuq.fem.testmeshes import gmsh_box

    mesh = gmsh_box(args.size)
    out = {"python": platform.python_version(), "mesh": {"size": args.size, "n_vertices": mesh.n_vertices,
                                                         "n_cells": mesh.n_cells}, "material": MATERIAL,
           "pressure_kPa": PRESSURE, "load_steps": args.load_steps}
    tip, sol, problem, seconds = lvuq_solve(mesh, args.load_steps, args.linear_solver)
    out["n_dofs"] = problem.n_dofs
    out["lvuq"] = {
        "converged": sol.converged, "reason": sol.reason, "load_factor": sol.load_factor, "wall_time": round(seconds, 3),
        "solve_time": round(sol.wall_time, 3), "assembly_time": round(sol.assembly_time, 3),
        "linear_time": round(sol.linear_time, 3), "newton_iterations": sol.newton_iterations,
        "total_newton_iterations": sol.total_iterations, "failed_steps": sol.failed_steps,
        "linear_solver": solver_name(args.linear_solver, problem.n_dofs), "linear_stats": sol.linear_stats,
        "tip_displacement": [round(float(x), 6) for x in tip],
    }
    if not args.skip_skfem:
        tip_s, its, seconds_s = skfem_solve(mesh.points, mesh.cells, args.load_steps)
        out["skfem"] = {"wall_time": round(seconds_s, 3), "newton_iterations": its,
                        "total_newton_iterations": int(sum(its)), "linear_solver": "scipy spsolve (SuperLU)",
                        "tip_displacement": [round(float(x), 6) for x in tip_s]}
        out["tip_difference"] = float(np.abs(tip - tip_s).max())
        out["speedup_skfem_over_lvuq"] = round(seconds_s / seconds, 2)
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
