"""Newton's method and adaptive load stepping.

:func:`newton` is the one Newton loop: residual, Jacobian, free dofs,
tolerances on the residual (relative and absolute) and on the increment; it
returns the history and raises :class:`~lvuq.errors.ConvergenceError`
carrying it. :func:`solve` drives a :class:`MechanicsProblem` from zero to
full load with adaptive steps (or from a warm start) and never raises for
non-convergence: it returns a :class:`Solution` with ``converged=False`` and
a reason.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from lvuq.errors import ConvergenceError, InputError
from lvuq.mechanics.linsolve import LinearSolver, make_linear_solver

__all__ = ["newton", "solve", "Solution", "NewtonHistory"]

log = logging.getLogger(__name__)


@dataclass
class NewtonHistory:
    """Per-iteration record: residual norms (free dofs) and increment norms."""

    residuals: list[float] = field(default_factory=list)
    increments: list[float] = field(default_factory=list)

    @property
    def iterations(self) -> int:
        """Number of linear solves (Newton updates) done."""
        return len(self.increments)


def newton(
    residual: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], object],
    u: np.ndarray,
    free: np.ndarray,
    linear_solve: Callable[[object, np.ndarray], np.ndarray],
    *,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    inc_tol: float = 1e-7,
    reference: float | None = None,
    max_iterations: int = 15,
    divergence: float = 1e4,
    forcing: float = 1e-3,
) -> tuple[np.ndarray, NewtonHistory]:
    """Solve ``residual(u)[free] = 0`` by Newton's method.

    Parameters
    ----------
    residual
        u (n,) -> full residual (n,).
    jacobian
        u (n,) -> tangent block on the free dofs (sparse, (k, k)).
    u
        Start (n,); the fixed dofs keep their values. Not modified.
    free
        Free dof indices (k,).
    linear_solve
        (A, b, rtol) -> x; ``rtol`` is the forcing term (relative residual
        wanted of an iterative solve), direct solvers ignore it.
    rtol, atol
        Converged when ``|r| <= max(atol, rtol * reference)`` ...
    inc_tol
        ... and the last increment ``|du| <= inc_tol * max(|u|, 1)`` (or the
        residual is already below 1e-3 times that tolerance).
    reference
        Residual scale for ``rtol``; default the initial residual norm.
    max_iterations
        Updates allowed.
    divergence
        Give up when the residual exceeds this factor times the initial one.
    forcing
        Largest forcing term; later ones shrink with the square of the
        residual reduction, keeping Newton's quadratic convergence.

    Returns
    -------
    u, history

    Raises
    ------
    ConvergenceError
        With the :class:`NewtonHistory` as ``history``.
    """
    with np.errstate(all="ignore"):  # non-finite values are detected and reported below
        return _newton(residual, jacobian, u, free, linear_solve, rtol, atol, inc_tol, reference, max_iterations, divergence, forcing)


def _newton(residual, jacobian, u, free, linear_solve, rtol, atol, inc_tol, reference, max_iterations, divergence, forcing):
    u = np.array(u, dtype=float, copy=True)
    hist = NewtonHistory()
    for it in range(max_iterations + 1):
        r = residual(u)[free]
        rn = float(np.linalg.norm(r))
        hist.residuals.append(rn)
        if not np.isfinite(rn):
            raise ConvergenceError(f"Newton: residual not finite at iteration {it} (inverted element?)", hist)
        if reference is None:
            reference = rn
        tol = max(atol, rtol * reference)
        if rn <= tol:
            small_step = hist.increments and hist.increments[-1] <= inc_tol * max(float(np.linalg.norm(u[free])), 1.0)
            if small_step or rn <= 1e-3 * tol or (it == 0 and rn == 0.0):
                return u, hist
        if it == max_iterations:
            break
        if it > 0 and rn > divergence * hist.residuals[0]:
            raise ConvergenceError(f"Newton: diverging, residual {rn:.3e} after {it} iterations (start {hist.residuals[0]:.3e})", hist)
        # Forcing term (Eisenstat-Walker type): loose far away, tight near the solution.
        eta = forcing if it == 0 else min(forcing, max(0.5 * (rn / hist.residuals[-2]) ** 2, 0.1 * tol / rn))
        try:
            du = linear_solve(jacobian(u), -r, eta)
        except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:  # e.g. an exactly singular factor
            raise ConvergenceError(f"Newton: linear solve failed at iteration {it}: {exc}", hist) from None
        if not np.all(np.isfinite(du)):
            raise ConvergenceError(f"Newton: linear solve gave non-finite values at iteration {it}", hist)
        u[free] += du
        hist.increments.append(float(np.linalg.norm(du)))
    raise ConvergenceError(f"Newton: not converged in {max_iterations} iterations, residual {hist.residuals[-1]:.3e}", hist)


@dataclass
class Solution:
    """Result of :func:`solve`.

    Attributes
    ----------
    u : (n_dofs,) displacement (cm), interleaved dofs; the last converged state if not converged
    converged : whether full load was reached
    reason : empty if converged, else why not
    load_factor : last converged load factor (1.0 when converged)
    load_factors : accepted load factors, in order
    newton_iterations : Newton updates per accepted step
    total_iterations : all Newton updates, failed attempts included
    failed_steps : attempts that were cut
    warm_start : ``"used"``, ``"failed"`` or ``"none"``
    residual_histories : residual norms of each accepted step
    wall_time, assembly_time, linear_time : seconds
    linear_stats : counters of the linear solver for this solve
    """

    u: np.ndarray
    converged: bool
    reason: str
    load_factor: float
    load_factors: list[float]
    newton_iterations: list[int]
    total_iterations: int
    failed_steps: int
    warm_start: str
    residual_histories: list[list[float]]
    wall_time: float
    assembly_time: float
    linear_time: float
    linear_stats: dict


def solve(
    problem,
    u0: np.ndarray | None = None,
    load_steps: int = 10,
    *,
    careful: bool = False,
    linear_solver: LinearSolver | str | None = None,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    inc_tol: float = 1e-4,
    step_rtol: float = 1e-3,
    max_iterations: int = 12,
    min_step: float = 1e-4,
    max_steps: int = 200,
    predictor: bool = True,
    forcing: float = 0.1,
) -> Solution:
    """Solve ``problem`` at load factor 1 with adaptive load stepping.

    Parameters
    ----------
    problem
        A :class:`~lvuq.mechanics.problem.MechanicsProblem` (or anything with
        ``residual``, ``jacobian``, ``free``, ``apply_dirichlet``, ``timers``).
    u0
        Warm start (n_dofs,): Newton at full load from ``u0`` first; on failure
        load stepping from zero.
    load_steps
        Initial number of increments (first step ``1 / load_steps``).
    careful
        Retry mode: first step four times smaller, growth 1.25 instead of 2,
        more iterations allowed, no extrapolated predictor.
    linear_solver
        A :class:`LinearSolver`, a name, or None for the measured fastest
        (``benchmarks/bench_linear_solvers.py``): ``"amg"`` for P1,
        ``"lu-reuse"`` for P2. Passing the same object to neighbouring
        solves keeps its factorisation / hierarchy.
    rtol, atol, inc_tol
        Newton tolerances at full load (see :func:`newton`); the residual
        reference is the out-of-balance force of the full load at the start.
    step_rtol
        Looser relative residual tolerance of intermediate steps (relative to
        the load factor times the reference; no increment test there).
    max_iterations
        Newton updates per step before the step is cut.
    min_step
        Smallest load increment; below it the solve gives up.
    max_steps
        Most step attempts.
    forcing
        Largest relative tolerance of iterative linear solves (see :func:`newton`).
    predictor
        Extrapolate the start of each step from the two previous states
        (secant); off in careful mode.
    """
    t_start = time.perf_counter()
    if linear_solver is None or isinstance(linear_solver, str):
        default = "amg" if getattr(problem, "element", "P1") == "P1" else "lu-reuse"
        linear_solver = make_linear_solver(linear_solver or default)
    linear_solver.bind(problem)
    lin0 = dict(linear_solver.stats)
    asm0 = problem.timers["assembly"]
    free = problem.free
    n = problem.n_dofs
    grow = 1.25 if careful else 2.0
    step = 1.0 / (4 * load_steps if careful else max(load_steps, 1))
    max_it = max_iterations + (6 if careful else 0)
    reference = float(np.linalg.norm(problem.residual(problem.apply_dirichlet(np.zeros(n), 1.0), 1.0)[free]))
    if reference == 0.0:
        reference = 1.0

    state = {"total": 0, "failed": 0}

    def attempt(u_start: np.ndarray, lam: float, final: bool):
        try:
            u, hist = newton(
                lambda v: problem.residual(v, lam),
                lambda v: problem.jacobian(v, lam, free),
                problem.apply_dirichlet(u_start, lam),
                free,
                linear_solver.solve,
                rtol=rtol if final else step_rtol,
                atol=atol,
                inc_tol=inc_tol if final else np.inf,
                forcing=forcing,
                reference=reference * (1.0 if final else max(lam, 1e-12)),
                max_iterations=max_it,
            )
        except (RuntimeError, FloatingPointError, np.linalg.LinAlgError) as exc:
            # ConvergenceError, or a singular factorisation: the step failed
            hist = getattr(exc, "history", None)
            state["total"] += hist.iterations if isinstance(hist, NewtonHistory) else 0
            state["failed"] += 1
            log.debug("load factor %.4g: %s", lam, exc)
            return None, exc
        state["total"] += hist.iterations
        return u, hist

    def result(u, converged, reason, lam, lams, its, hists, warm):
        stats = {k: linear_solver.stats[k] - lin0[k] for k in lin0}
        return Solution(
            u=u, converged=converged, reason=reason, load_factor=lam, load_factors=lams, newton_iterations=its,
            total_iterations=state["total"], failed_steps=state["failed"], warm_start=warm, residual_histories=hists,
            wall_time=time.perf_counter() - t_start, assembly_time=problem.timers["assembly"] - asm0,
            linear_time=stats["seconds"], linear_stats=stats,
        )

    warm = "none"
    if u0 is not None:
        u0 = np.asarray(u0, dtype=float)
        if u0.shape != (n,):
            raise InputError(f"solve: warm start u0 has shape {u0.shape}; expected ({n},)")
        u, out = attempt(u0, 1.0, True)
        if u is not None:
            return result(u, True, "", 1.0, [1.0], [out.iterations], [out.residuals], "used")
        warm = "failed"

    lam, u = 0.0, np.zeros(n)
    prev_lam, prev_u = None, None
    lams, its, hists = [], [], []
    attempts = 0
    while lam < 1.0:
        if attempts >= max_steps:
            return result(u, False, f"gave up after {attempts} load-step attempts at load factor {lam:.4g}", lam, lams, its, hists, warm)
        attempts += 1
        target = min(1.0, lam + step)
        if 1.0 - target < 0.1 * step:
            target = 1.0
        guess = u
        if prev_u is not None and predictor and not careful:
            guess = u + (target - lam) / (lam - prev_lam) * (u - prev_u)  # secant predictor
        new, out = attempt(guess, target, target == 1.0)
        if new is None and guess is not u:
            new, out = attempt(u, target, target == 1.0)
        if new is None:
            step *= 0.25 if careful else 0.5
            if step < min_step:
                reason = f"load step below minimum {min_step:g} at load factor {lam:.4g}: {out}"
                return result(u, False, reason, lam, lams, its, hists, warm)
            continue
        prev_lam, prev_u, lam, u = lam, u, target, new
        lams.append(lam)
        its.append(out.iterations)
        hists.append(out.residuals)
        if out.iterations <= 4:
            step = min(step * grow, 1.0)
        elif out.iterations > 8:
            step *= 0.7
    return result(u, True, "", 1.0, lams, its, hists, warm)
