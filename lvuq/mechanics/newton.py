"""Newton's method and adaptive load stepping.

:func:`newton` is the one Newton loop: residual, Jacobian, free dofs,
tolerances (:class:`NewtonOptions`) on the residual and the increment; it
returns the :class:`NewtonHistory` and raises
:class:`~lvuq.errors.ConvergenceError` carrying it. :func:`load_stepping`
drives the load factor from 0 to 1 with adaptive steps (:class:`StepControl`).
:func:`solve` puts both together for a :class:`MechanicsProblem` (with an
optional warm start) and never raises for non-convergence: it returns a
:class:`Solution` with ``converged=False`` and a reason.

Round-off floor (issue 9). A residual evaluated in floating point cannot be
driven below the rounding error of its own terms, so a fixed tolerance
``rtol * |r_0|`` can ask for the impossible when the assembled terms are
much larger than the load (stiff penalty K, large rotations, small
pressure: the Land beam stalls at ~3e-12 with a tolerance of ~2e-12). Each
iteration therefore measures the floor

    floor = floor_factor * eps * ( || (|A| |u|)_free || + || r_abs,free || ),

with ``|A|`` the entrywise absolute value of the last assembled tangent
(the rounding of ``grad u`` from nodal values is ``eps |u|`` per term and
reaches the residual through the tangent), ``r_abs`` the assembled absolute
values of the element and facet contributions (the rounding of the sums
themselves) and ``eps`` the machine epsilon. A residual at or below the
floor is converged, at every load step the same way; above it the usual
tests apply with ``max(atol, rtol * reference, floor)``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from lvuq.errors import ConvergenceError, InputError
from lvuq.mechanics.linsolve import LinearSolver, choose_linear_solver, make_linear_solver

__all__ = ["newton", "solve", "load_stepping", "Solution", "NewtonHistory", "NewtonOptions", "StepControl"]

log = logging.getLogger(__name__)

EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class NewtonOptions:
    """Tolerances of one Newton solve.

    Attributes
    ----------
    rtol, atol
        Converged when ``|r| <= max(atol, rtol * reference, floor)`` ...
    inc_tol
        ... and the last increment ``|du| <= inc_tol * max(|u|, 1)`` (or the
        residual is already below 1e-3 times that tolerance, or at the floor).
    max_iterations
        Updates allowed.
    divergence
        Give up when the residual exceeds this factor times the initial one.
    forcing
        Largest forcing term (relative tolerance of iterative linear solves);
        later ones shrink with the square of the residual reduction, keeping
        Newton's quadratic convergence.
    floor_factor
        Factor of the round-off floor (module docstring). The estimate is a
        bound (absolute values throughout): Newton iterated past convergence
        stalls at 7-10% of the floor with factor 1 (Land beam P2, K = 1000
        kPa; lv-coarse P1 and P2), so 1 leaves a margin of 10 and accepts
        nothing that more iterations could improve by more than that.
    """

    rtol: float = 1e-9
    atol: float = 1e-12
    inc_tol: float = 1e-7
    max_iterations: int = 15
    divergence: float = 1e4
    forcing: float = 1e-3
    floor_factor: float = 1.0


@dataclass
class NewtonHistory:
    """Per-iteration record: residual norms (free dofs), round-off floors and increment norms."""

    residuals: list[float] = field(default_factory=list)
    increments: list[float] = field(default_factory=list)
    floors: list[float] = field(default_factory=list)

    @property
    def iterations(self) -> int:
        """Number of linear solves (Newton updates) done."""
        return len(self.increments)


def _split(out) -> tuple[np.ndarray, np.ndarray | None]:
    """A residual callable returns ``r`` or ``(r, r_abs)``."""
    if isinstance(out, tuple):
        return out[0], out[1]
    return out, None


def _abs_matrix(A):
    """``|A|`` entrywise; for CSR without copying the structure."""
    if isinstance(A, sp.csr_matrix):
        return sp.csr_matrix((np.abs(A.data), A.indices, A.indptr), shape=A.shape, copy=False)
    return abs(A)


def _converged(rn: float, floor: float, tol: float, hist: NewtonHistory, u_norm: float, opts: NewtonOptions) -> bool:
    if rn <= floor or rn == 0.0:
        return True
    if rn > tol:
        return False
    small_step = bool(hist.increments) and hist.increments[-1] <= opts.inc_tol * max(u_norm, 1.0)
    return small_step or rn <= 1e-3 * tol


def newton(
    residual: Callable[[np.ndarray], np.ndarray | tuple[np.ndarray, np.ndarray]],
    jacobian: Callable[[np.ndarray], object],
    u: np.ndarray,
    free: np.ndarray,
    linear_solve: Callable[[object, np.ndarray, float], np.ndarray],
    options: NewtonOptions | None = None,
    *,
    reference: float | None = None,
    **overrides,
) -> tuple[np.ndarray, NewtonHistory]:
    """Solve ``residual(u)[free] = 0`` by Newton's method.

    Parameters
    ----------
    residual
        u (n,) -> full residual (n,), or ``(r, r_abs)`` with ``r_abs`` (n,)
        the assembled absolute values of its terms (for the round-off floor).
    jacobian
        u (n,) -> tangent block on the free dofs (sparse or dense, (k, k)).
    u
        Start (n,); the fixed dofs keep their values. Not modified.
    free
        Free dof indices (k,).
    linear_solve
        (A, b, rtol) -> x; ``rtol`` is the forcing term (relative residual
        wanted of an iterative solve), direct solvers ignore it.
    options
        :class:`NewtonOptions`; keyword ``overrides`` (``rtol=...``,
        ``max_iterations=...``) replace single fields.
    reference
        Residual scale for ``rtol``; default the initial residual norm.

    Returns
    -------
    u, history

    Raises
    ------
    ConvergenceError
        With the :class:`NewtonHistory` as ``history``.
    """
    opts = dataclasses.replace(options or NewtonOptions(), **overrides)
    with np.errstate(all="ignore"):  # non-finite values are detected and reported
        return _iterate(residual, jacobian, np.array(u, dtype=float, copy=True), free, linear_solve, opts, reference)


def _iterate(residual, jacobian, u, free, linear_solve, opts: NewtonOptions, reference):
    hist = NewtonHistory()
    tangent_scale = 0.0  # | |A_prev| |u| | of the last tangent
    A_abs = None
    for it in range(opts.max_iterations + 1):
        r, r_abs = _split(residual(u))
        r = r[free]
        rn = float(np.linalg.norm(r))
        hist.residuals.append(rn)
        if not np.isfinite(rn):
            raise ConvergenceError(f"Newton: residual not finite at iteration {it} (inverted element?)", hist)
        if A_abs is not None:
            tangent_scale = float(np.linalg.norm(A_abs @ np.abs(u[free])))
        term_scale = float(np.linalg.norm(r_abs[free])) if r_abs is not None else 0.0
        floor = opts.floor_factor * EPS * (tangent_scale + term_scale)
        hist.floors.append(floor)
        if reference is None:
            reference = rn
        tol = max(opts.atol, opts.rtol * reference, floor)
        if _converged(rn, floor, tol, hist, float(np.linalg.norm(u[free])), opts):
            return u, hist
        if it == opts.max_iterations:
            break
        if it > 0 and rn > opts.divergence * hist.residuals[0]:
            raise ConvergenceError(f"Newton: diverging, residual {rn:.3e} after {it} iterations (start {hist.residuals[0]:.3e})", hist)
        # Forcing term (Eisenstat-Walker type): loose far away, tight near the solution.
        eta = opts.forcing if it == 0 else min(opts.forcing, max(0.5 * (rn / hist.residuals[-2]) ** 2, 0.1 * tol / rn))
        try:
            A = jacobian(u)
            du = linear_solve(A, -r, eta)
        except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:  # e.g. an exactly singular factor
            raise ConvergenceError(f"Newton: linear solve failed at iteration {it}: {exc}", hist) from None
        if not np.all(np.isfinite(du)):
            raise ConvergenceError(f"Newton: linear solve gave non-finite values at iteration {it}", hist)
        A_abs = _abs_matrix(A)
        u[free] += du
        hist.increments.append(float(np.linalg.norm(du)))
    raise ConvergenceError(
        f"Newton: not converged in {opts.max_iterations} iterations, residual {hist.residuals[-1]:.3e} "
        f"(tolerance {max(opts.atol, opts.rtol * reference, hist.floors[-1]):.3e}, round-off floor {hist.floors[-1]:.3e})",
        hist)


# ------------------------------------------------------------------ load stepping
@dataclass(frozen=True)
class StepControl:
    """Adaptive load stepping.

    Attributes
    ----------
    load_steps
        Initial number of increments (first step ``1 / load_steps``).
    careful
        Retry mode: first step four times smaller, growth 1.25 instead of 2,
        cuts by 4 instead of 2, no extrapolated predictor.
    min_step
        Smallest load increment; below it the solve gives up.
    max_steps
        Most step attempts.
    predictor
        Extrapolate the start of each step from the two previous states (secant).
    """

    load_steps: int = 10
    careful: bool = False
    min_step: float = 1e-4
    max_steps: int = 200
    predictor: bool = True

    @property
    def first_step(self) -> float:
        return 1.0 / (4 * self.load_steps if self.careful else max(self.load_steps, 1))

    @property
    def grow(self) -> float:
        return 1.25 if self.careful else 2.0

    @property
    def cut(self) -> float:
        return 0.25 if self.careful else 0.5


@dataclass
class StepRecord:
    """What load stepping accepted: load factors, Newton updates and residual histories per step."""

    load_factors: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    residuals: list[list[float]] = field(default_factory=list)

    def accept(self, lam: float, hist: NewtonHistory) -> None:
        self.load_factors.append(lam)
        self.iterations.append(hist.iterations)
        self.residuals.append(hist.residuals)


Attempt = Callable[[np.ndarray, float], tuple[np.ndarray | None, object]]


def load_stepping(attempt: Attempt, u_zero: np.ndarray, control: StepControl) -> tuple[np.ndarray, float, StepRecord, str]:
    """Drive the load factor from 0 to 1.

    Parameters
    ----------
    attempt
        ``(u_start, load_factor) -> (u, history)`` on success or ``(None, exception)``.
    u_zero
        The state at load factor 0 (n,).
    control
        Step sizes and limits.

    Returns
    -------
    u, load_factor, record, reason
        The last accepted state and load factor (1.0 and ``reason == ""`` on success).
    """
    lam, u = 0.0, u_zero
    prev_lam, prev_u = None, None
    step = control.first_step
    record = StepRecord()
    for attempts in range(control.max_steps):
        target = min(1.0, lam + step)
        if 1.0 - target < 0.1 * step:
            target = 1.0
        guess = u
        if prev_u is not None and control.predictor and not control.careful:
            guess = u + (target - lam) / (lam - prev_lam) * (u - prev_u)  # secant predictor
        new, out = attempt(guess, target)
        if new is None and guess is not u:
            new, out = attempt(u, target)
        if new is None:
            step *= control.cut
            if step < control.min_step:
                return u, lam, record, f"load step below minimum {control.min_step:g} at load factor {lam:.4g}: {out}"
            continue
        prev_lam, prev_u, lam, u = lam, u, target, new
        record.accept(lam, out)
        if lam >= 1.0:
            return u, 1.0, record, ""
        if out.iterations <= 4:
            step = min(step * control.grow, 1.0)
        elif out.iterations > 8:
            step *= 0.7
    return u, lam, record, f"gave up after {control.max_steps} load-step attempts at load factor {lam:.4g}"


# ------------------------------------------------------------------------ solve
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


class _Attempts:
    """Newton at one load factor on a problem, counting updates, failures, time and linear-solver work."""

    def __init__(self, problem, linear_solver: LinearSolver, final: NewtonOptions, step_rtol: float, reference: float,
                 t_start: float, assembly0: float, linear0: dict):
        self.t_start, self.assembly0, self.linear0 = t_start, assembly0, linear0
        self.problem, self.linear_solver = problem, linear_solver
        self.final = final
        self.intermediate = dataclasses.replace(final, rtol=step_rtol, inc_tol=np.inf)
        self.reference = reference
        self.total = 0
        self.failed = 0

    def __call__(self, u_start: np.ndarray, lam: float):
        pb = self.problem
        final = lam >= 1.0
        opts = self.final if final else self.intermediate
        try:
            # Newton runs on the coordinates w = T^T u of the constraint basis (w = u without normal constraints)
            w, hist = newton(
                lambda w: pb.basis_residual(w, lam),
                lambda w: pb.jacobian(pb.from_basis(w), lam, pb.free),
                pb.to_basis(pb.apply_dirichlet(u_start, lam)),
                pb.free,
                self.linear_solver.solve,
                opts,
                reference=self.reference * (1.0 if final else max(lam, 1e-12)),
            )
        except (RuntimeError, FloatingPointError, np.linalg.LinAlgError) as exc:
            # ConvergenceError, or a singular factorisation: the step failed
            hist = getattr(exc, "history", None)
            self.total += hist.iterations if isinstance(hist, NewtonHistory) else 0
            self.failed += 1
            log.debug("load factor %.4g: %s", lam, exc)
            return None, exc
        self.total += hist.iterations
        return pb.from_basis(w), hist

    def solution(self, u: np.ndarray, reason: str, lam: float, record: StepRecord, warm: str) -> Solution:
        stats = {k: self.linear_solver.stats[k] - self.linear0[k] for k in self.linear0}
        return Solution(
            u=u, converged=not reason, reason=reason, load_factor=lam, load_factors=record.load_factors,
            newton_iterations=record.iterations, total_iterations=self.total, failed_steps=self.failed,
            warm_start=warm, residual_histories=record.residuals, wall_time=time.perf_counter() - self.t_start,
            assembly_time=self.problem.timers["assembly"] - self.assembly0, linear_time=stats["seconds"],
            linear_stats=stats,
        )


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
        its ``basis_residual``, ``jacobian``, ``free``, ``to_basis``,
        ``from_basis``, ``apply_dirichlet``, ``timers``).
    u0
        Warm start (n_dofs,): Newton at full load from ``u0`` first; on failure
        load stepping from zero.
    load_steps, careful, min_step, max_steps, predictor
        See :class:`StepControl`; careful mode also allows 6 more iterations.
    linear_solver
        A :class:`LinearSolver`, a name, or None for the measured fastest
        (:func:`~lvuq.mechanics.linsolve.choose_linear_solver`,
        ``benchmarks/bench_linear_solvers.py``). Passing the same object to
        neighbouring solves keeps its factorisation / hierarchy.
    rtol, atol, inc_tol, max_iterations, forcing
        Newton tolerances at full load (see :class:`NewtonOptions`); the residual
        reference is the out-of-balance force of the full load at the start.
    step_rtol
        Looser relative residual tolerance of intermediate steps (relative to
        the load factor times the reference; no increment test there). The
        round-off floor is the same at every step.
    """
    t_start = time.perf_counter()
    if linear_solver is None or isinstance(linear_solver, str):
        default = choose_linear_solver(getattr(problem, "element", "P1"), problem.n_dofs)
        linear_solver = make_linear_solver(linear_solver or default)
    linear_solver.bind(problem)
    linear0, assembly0 = dict(linear_solver.stats), problem.timers["assembly"]
    n = problem.n_dofs
    control = StepControl(load_steps, careful, min_step, max_steps, predictor)
    options = NewtonOptions(rtol=rtol, atol=atol, inc_tol=inc_tol, forcing=forcing,
                            max_iterations=max_iterations + (6 if careful else 0))
    start = problem.to_basis(problem.apply_dirichlet(np.zeros(n), 1.0))
    reference = float(np.linalg.norm(problem.basis_residual(start, 1.0)[0][problem.free]))
    attempt = _Attempts(problem, linear_solver, options, step_rtol, reference if reference > 0.0 else 1.0,
                        t_start, assembly0, linear0)

    warm = "none"
    if u0 is not None:
        u0 = np.asarray(u0, dtype=float)
        if u0.shape != (n,):
            raise InputError(f"solve: warm start u0 has shape {u0.shape}; expected ({n},)")
        u, out = attempt(u0, 1.0)
        if u is not None:
            record = StepRecord()
            record.accept(1.0, out)
            return attempt.solution(u, "", 1.0, record, "used")
        warm = "failed"
    u, lam, record, reason = load_stepping(attempt, np.zeros(n), control)
    return attempt.solution(u, reason, lam, record, warm)
