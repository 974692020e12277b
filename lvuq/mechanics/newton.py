"""Newton's method with tolerances on the residual and the increment, and a round-off floor.

:func:`newton` is the one Newton loop: residual, Jacobian, free dofs,
tolerances (:class:`NewtonOptions`) on the residual and the increment; it
returns the :class:`NewtonHistory` and raises
:class:`~lvuq.errors.ConvergenceError` carrying it. :func:`load_stepping`
(:mod:`lvuq.mechanics.loadstep`) drives the load factor from 0 to 1 with
adaptive steps; :func:`lvuq.mechanics.solution.solve` puts both together for a
:class:`MechanicsProblem`.

Round-off floor. A residual evaluated in floating point cannot be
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
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from lvuq.errors import ConvergenceError

__all__ = ["EPS", "newton", "NewtonHistory", "NewtonOptions"]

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
    chord
        Reuse the previous tangent (a chord step, no assembly) when that one
        step is predicted to reach ``chord`` times the tolerance (the prediction
        was within a factor 3 on the LV and beam solves measured): in the
        quadratic regime ``r_{k+1} ~ c r_k^2`` with ``c = r_k / r_{k-1}^2``, and
        a step on the tangent of the previous iterate leaves ``~ r_k^2 / r_{k-1}``.
        That is the last update of most converged solves (it saves one tangent
        assembly, 15% of a warm lv-medium P2 solve); the test of convergence is
        unchanged (the true residual), a chord step that falls short is
        followed by a Newton step, and one that does not decrease the residual
        is undone (a Newton step from the state before it, no more chord steps
        in that solve). Load stepping uses it at full load only: on the Land
        beam (K / C = 500) chord steps at intermediate loads raised the residual
        and took it from 31 to 47 Newton updates. 0 disables.
    backtrack
        Halvings allowed of a Newton update that does not decrease the
        residual norm (a backtracking line search on ``|r|``; the trial
        residual is the next iteration's, so an accepted full step costs
        nothing extra). 0 (default): full steps. Used by
        :func:`lvuq.mechanics.solution.solve` for a warm start that full steps
        cannot take (the P1 start of a Holzapfel-Ogden P2 solve).
    """

    rtol: float = 1e-9
    atol: float = 1e-12
    inc_tol: float = 1e-7
    max_iterations: int = 15
    divergence: float = 1e4
    forcing: float = 1e-3
    floor_factor: float = 1.0
    chord: float = 0.3
    backtrack: int = 0


@dataclass
class NewtonHistory:
    """Per-iteration record: residual norms (free dofs), round-off floors and increment norms;
    ``chord_steps``: updates that reused the previous tangent (:attr:`NewtonOptions.chord`), and
    ``chord_reverted``: chord steps undone because the residual did not decrease (not in the record)."""

    residuals: list[float] = field(default_factory=list)
    increments: list[float] = field(default_factory=list)
    floors: list[float] = field(default_factory=list)
    chord_steps: int = 0
    chord_reverted: int = 0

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


def _backtrack(residual, u, du, free, rn: float, halvings: int):
    """Halve the update ``du`` just added to ``u`` (both in place) until the residual norm is below ``rn``, at most
    ``halvings`` times; returns the residual at the final ``u`` (the next iteration's)."""
    out = _split(residual(u))
    for _ in range(halvings):
        if float(np.linalg.norm(out[0][free])) < rn:  # False for NaN
            break
        du *= 0.5
        u[free] -= du
        out = _split(residual(u))
    return out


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
    chord_ok, undo = opts.chord > 0.0, None  # undo: (du, r, r_abs, |r|) before the last chord step
    trial = None  # the residual at u after a backtracking search
    for it in range(opts.max_iterations + 1):
        r, r_abs = trial if trial is not None else _split(residual(u))
        trial = None
        r = r[free]
        rn = float(np.linalg.norm(r))
        if undo is not None and not rn < undo[3]:  # the chord step did not help: back, then a Newton step
            u[free] -= undo[0]
            r, r_abs, rn = undo[1], undo[2], undo[3]
            hist.increments.pop()
            hist.chord_steps -= 1
            hist.chord_reverted += 1
            chord_ok, undo = False, None
            floor = hist.floors[-1]
        else:
            undo = None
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
        chord = chord_ok and A_abs is not None and rn * rn <= opts.chord * tol * hist.residuals[-2]
        try:
            if chord:
                hist.chord_steps += 1
            else:
                A = jacobian(u)
            du = linear_solve(A, -r, eta)
        except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:  # e.g. an exactly singular factor
            raise ConvergenceError(f"Newton: linear solve failed at iteration {it}: {exc}", hist) from None
        if not np.all(np.isfinite(du)):
            raise ConvergenceError(f"Newton: linear solve gave non-finite values at iteration {it}", hist)
        if chord:
            undo = (du, r, r_abs, rn)
        else:
            A_abs = _abs_matrix(A)
        u[free] += du
        if opts.backtrack and not chord:
            trial = _backtrack(residual, u, du, free, rn, opts.backtrack)
        hist.increments.append(float(np.linalg.norm(du)))
    raise ConvergenceError(
        f"Newton: not converged in {opts.max_iterations} iterations, residual {hist.residuals[-1]:.3e} "
        f"(tolerance {max(opts.atol, opts.rtol * reference, hist.floors[-1]):.3e}, round-off floor {hist.floors[-1]:.3e})",
        hist)
