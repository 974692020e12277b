"""One nonlinear solve of a :class:`~lvuq.mechanics.problem.MechanicsProblem` to full load.

:func:`solve` puts Newton (:mod:`lvuq.mechanics.newton`) and load stepping
(:mod:`lvuq.mechanics.loadstep`) together, with an optional warm start, a
retry in careful mode, and never raises for non-convergence: it returns a
:class:`Solution` with ``converged=False`` and the reason.

Stops (``stops=``): load factors that the load stepping lands on exactly, the
converged states there kept in :attr:`Solution.stop_states` (a
pressure-volume curve). Newton at a stop converges to ``stop_rtol`` times
the stop's load factor times the reference residual (no increment test),
the full load to the full tolerances as without stops. Measured on
lv-medium P1 (``benchmarks/bench_solve.py --pv --pv-check``, ten stops): with
the default ``stop_rtol = 1e-3`` the cavity volumes at the stops differ from
solves to the full tolerance at each pressure by at most 5.1e-5 relative
(1e-4: 7.3e-6, at 1.4-1.7x the cost of a cold solve instead of 1.07-1.13x);
on lv-coarse (four stops) by at most 6.8e-5 in 24 curves, from zero or warm
started. Where within that a stop lands depends on the Newton path, which
depends on when the linear solver refactors (a timed balance), so two runs
of one curve may differ by up to about 1e-4 at the stops. Between
stops the predictor is quadratic (the polynomial through the last three
states). A warm start ``u0`` (one state) cannot give the states
at the stops; with stops it is not used and the solve steps from zero (the
cost of a cold solve). A warm start ``path`` (one guess per stop, e.g. the
stop states of a neighbouring sample or of a coarser element) is: Newton at
each stop from the previous stop's state plus the guesses' increment, and
load stepping from the last converged stop if one fails.

A warm start ``u0`` that full Newton steps cannot take to equilibrium gets a
second attempt at full load with a backtracking line search on the residual
norm (:attr:`~lvuq.mechanics.newton.NewtonOptions.backtrack`, at most
:data:`BACKTRACK` halvings, twice the iterations) before load stepping from
zero (``warm_start = "damped"``). The case is the P1 start of a
Holzapfel-Ogden P2 LV solve (:meth:`lvuq.lv.model.LVForwardMap.solve`),
where the start stretches some fibers more than P2's solution does and the
first full step takes the exponential fiber term far past equilibrium (on
lv-coarse from a one-point P1 start: I4f from 1.59 to 2.3, J down to 0.2,
the residual from 39 to 1e38 times the reference; a quarter step lowers
it). Measured on lv-medium P2 (2026-12-24): 1 failed and 12 damped updates
from the P1 start, 19 s CPU, against 32 updates and 2 cut steps, 42 s,
loading P2 from zero.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from lvuq.errors import InputError
from lvuq.mechanics.linsolve import LinearSolver, choose_linear_solver, make_linear_solver
from lvuq.mechanics.loadstep import StepControl, StepRecord, check_stops, load_stepping
from lvuq.mechanics.newton import NewtonHistory, NewtonOptions, newton

__all__ = ["Solution", "default_forcing", "solve"]

log = logging.getLogger(__name__)

#: Halvings of a Newton update allowed in the second attempt from a warm start (:func:`solve`).
BACKTRACK = 6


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
    warm_start : ``"used"``, ``"damped"`` (the second, damped attempt from ``u0`` converged), ``"failed"`` or
        ``"none"`` (the LV model: ``"P1"``, ``"P1 damped"`` or ``"P1 failed"`` for a P2 solve started from the P1
        solution); ``"path"`` / ``"path failed"`` for a ``path`` warm start
    stop_states : (n_dofs,) states at the ``stops`` of :func:`solve`, in order (fewer if not converged)
    residual_histories : residual norms of each accepted step
    floor_histories : the round-off floor of each of those residuals (:mod:`lvuq.mechanics.newton`)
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
    floor_histories: list[list[float]]
    wall_time: float
    assembly_time: float
    linear_time: float
    linear_stats: dict
    stop_states: list[np.ndarray] = dataclasses.field(default_factory=list)


class _Attempts:
    """Newton at one load factor on a problem, counting updates, failures, time and linear-solver work."""

    def __init__(self, problem, linear_solver: LinearSolver, final: NewtonOptions, step_rtol: float, reference: float,
                 t_start: float, assembly0: float, linear0: dict, stops: tuple[float, ...] = (),
                 stop_rtol: float = 1e-3):
        self.t_start, self.assembly0, self.linear0 = t_start, assembly0, linear0
        self.problem, self.linear_solver = problem, linear_solver
        self.final = final
        self.intermediate = dataclasses.replace(final, rtol=step_rtol, inc_tol=np.inf, chord=0.0)
        self.at_stop = dataclasses.replace(final, rtol=stop_rtol, inc_tol=np.inf, chord=0.0)
        self.stops = frozenset(stops)
        self.reference = reference
        self.total = 0
        self.failed = 0

    def __call__(self, u_start: np.ndarray, lam: float):
        final = lam >= 1.0
        opts = self.final if final else (self.at_stop if lam in self.stops else self.intermediate)
        return self.run(u_start, lam, opts, self.reference * (1.0 if final else max(lam, 1e-12)))

    def run(self, u_start: np.ndarray, lam: float, opts: NewtonOptions, reference: float):
        """Newton at load factor ``lam`` from ``u_start`` with ``opts``, ``rtol`` relative to ``reference``."""
        pb = self.problem
        try:
            # Newton runs on the coordinates w = T^T u of the constraint basis (w = u without normal constraints)
            w, hist = newton(
                lambda w: pb.basis_residual(w, lam),
                lambda w: pb.jacobian(pb.from_basis(w), lam, pb.free),
                pb.to_basis(pb.apply_dirichlet(u_start, lam)),
                pb.free,
                self.linear_solver.solve,
                opts,
                reference=reference,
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
        return Solution(stop_states=record.stop_states,
            u=u, converged=not reason, reason=reason, load_factor=lam, load_factors=record.load_factors,
            newton_iterations=record.iterations, total_iterations=self.total, failed_steps=self.failed,
            warm_start=warm, residual_histories=record.residuals, floor_histories=record.floors, wall_time=time.perf_counter() - self.t_start,
            assembly_time=self.problem.timers["assembly"] - self.assembly0, linear_time=stats["seconds"],
            linear_stats=stats,
        )


def default_forcing(material) -> float:
    """Largest forcing term of inexact Newton for a material: ``0.1 / sqrt(kappa)`` (at most 0.1).

    A linear solve stopped at a relative residual ``eta`` leaves an error
    that can be ``sqrt(kappa)`` times larger in the energy of the soft
    (shear, bending) modes when the tangent's stiff volumetric modes are
    ``kappa`` times stiffer; ``kappa`` is the law's
    :attr:`~lvuq.mechanics.material.MaterialLaw.stiffness_contrast` (``K / C``
    for the nearly incompressible Guccione law, ``K / a`` for
    Holzapfel-Ogden, ``K / mu`` for neo-Hookean). Measured (whole solves,
    ``benchmarks/bench_solve.py``): the LV (K / C = 9, 0.033) takes the same
    Newton updates as with 0.1, and the Land beam (K / C = 500, 0.0045)
    reaches full load in 28 updates with no cut step instead of 288 updates
    and 3 cuts with 0.1. Objects without a contrast get 0.1.

    >>> from lvuq.mechanics.guccione import Guccione
    >>> round(default_forcing(Guccione(C=2.0, K=1000.0, bff=8.0, bxx=2.0, bfx=4.0)), 5)
    0.00447
    """
    try:
        ratio = float(material.stiffness_contrast)
    except (AttributeError, TypeError, ValueError, ZeroDivisionError):
        return 0.1
    return 0.1 / float(np.sqrt(ratio)) if ratio > 1.0 else 0.1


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
    forcing: float | None = None,
    stops=(),
    path: np.ndarray | None = None,
    stop_rtol: float = 1e-3,
) -> Solution:
    """Solve ``problem`` at load factor 1 with adaptive load stepping.

    Parameters
    ----------
    problem
        A :class:`~lvuq.mechanics.problem.MechanicsProblem` (or anything with
        its ``basis_residual``, ``jacobian``, ``free``, ``to_basis``,
        ``from_basis``, ``apply_dirichlet``, ``timers``).
    u0
        Warm start (n_dofs,): Newton at full load from ``u0`` first; if that
        fails, the same with a backtracking line search and twice the
        iterations (module docstring); if that fails too, load stepping from
        zero.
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
        ``forcing`` (largest relative tolerance of an iterative linear solve)
        defaults to :func:`default_forcing` of the problem's material.
    step_rtol
        Looser relative residual tolerance of intermediate steps (relative to
        the load factor times the reference; no increment test there). The
        round-off floor is the same at every step.
    stops
        Load factors in (0, 1] to land on exactly (module docstring); their
        converged states are :attr:`Solution.stop_states`. With stops, ``u0``
        is not used.
    stop_rtol
        Relative residual tolerance at the stops below full load (module docstring).
    path
        Warm start at the stops, (len(stops), n_dofs): guesses of the states
        there (module docstring); only with ``stops``.
    """
    t_start = time.perf_counter()
    if linear_solver is None or isinstance(linear_solver, str):
        default = choose_linear_solver(getattr(problem, "element", "P1"), problem.n_dofs)
        linear_solver = make_linear_solver(linear_solver or default)
    linear_solver.bind(problem)
    linear0, assembly0 = dict(linear_solver.stats), problem.timers["assembly"]
    n = problem.n_dofs
    control = StepControl(load_steps, careful, min_step, max_steps, predictor)
    if forcing is None:
        forcing = default_forcing(getattr(problem, "material", None))
    options = NewtonOptions(rtol=rtol, atol=atol, inc_tol=inc_tol, forcing=forcing,
                            max_iterations=max_iterations + (6 if careful else 0))
    start = problem.to_basis(problem.apply_dirichlet(np.zeros(n), 1.0))
    reference = float(np.linalg.norm(problem.basis_residual(start, 1.0)[0][problem.free]))
    stops = check_stops(stops)
    attempt = _Attempts(problem, linear_solver, options, step_rtol, reference if reference > 0.0 else 1.0,
                        t_start, assembly0, linear0, stops, stop_rtol)

    warm = "none"
    if stops:
        return _solve_with_stops(attempt, np.zeros(n), control, stops, path)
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
        # full Newton steps overshoot from it: the same Newton with a backtracking line search (NewtonOptions.backtrack)
        damped = dataclasses.replace(attempt.final, backtrack=BACKTRACK, max_iterations=2 * attempt.final.max_iterations)
        u, out = attempt.run(u0, 1.0, damped, attempt.reference)
        if u is not None:
            record = StepRecord()
            record.accept(1.0, out)
            return attempt.solution(u, "", 1.0, record, "damped")
    u, lam, record, reason = load_stepping(attempt, np.zeros(n), control)
    return attempt.solution(u, reason, lam, record, warm)


def _solve_with_stops(attempt: _Attempts, u_zero: np.ndarray, control: StepControl, stops: tuple[float, ...],
                      path: np.ndarray | None) -> Solution:
    """Load stepping through the stops, first along a warm-start ``path`` when one is given."""
    n = u_zero.size
    if path is None:
        u, lam, record, reason = load_stepping(attempt, u_zero, control, stops)
        return attempt.solution(u, reason, lam, record, "none")
    path = np.asarray(path, dtype=float)
    if path.shape != (len(stops), n):
        raise InputError(f"solve: warm start path has shape {path.shape}; expected ({len(stops)}, {n})")
    lam, u, guess, record = 0.0, u_zero, u_zero, StepRecord()
    for stop, g in zip(stops, path):
        new, out = attempt(u + (g - guess), stop)  # the previous state plus the path's increment
        if new is None:
            break
        lam, u, guess = stop, new, g
        record.accept(lam, out)
        record.stop_states.append(u)
    else:
        return attempt.solution(u, "", 1.0, record, "path") if lam >= 1.0 else \
            _continue(attempt, u_zero, control, stops, lam, u, record, "path")
    return _continue(attempt, u_zero, control, stops, lam, u, record, "path failed")


def _continue(attempt, u_zero, control, stops, lam, u, record, warm) -> Solution:
    u, lam, record, reason = load_stepping(attempt, u_zero, control, stops, start=(lam, u, record))
    return attempt.solution(u, reason, lam, record, warm)
