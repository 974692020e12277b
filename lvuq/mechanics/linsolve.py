"""Linear solvers for the Newton tangent systems.

All solvers share one small interface: ``bind(problem)`` (once per problem:
dof coordinates for the near-null space; state is kept while the free dofs
are the same), ``reset()``, ``solve(A, b, rtol) -> x`` and a ``stats`` dict
(solves, factorizations, krylov iterations, seconds).

- :class:`DirectLU` ("lu" with SuperLU, "pardiso" with MKL PARDISO): a
  factorisation of every system.
- :class:`ReusedLU` ("lu-reuse", "pardiso-reuse", "pardiso-sym",
  "pardiso-sym-single"): the factors of an earlier tangent ("pardiso-sym":
  PARDISO's Cholesky (or, where it is indefinite, LDL^T) factors of its symmetric part, in single precision for
  "-single") precondition right-preconditioned GMRES
  (:mod:`lvuq.mechanics.krylov`) on the current one; the matrix is
  refactored when GMRES needed many iterations or took longer than a
  factorisation. The factors survive across Newton iterations, load steps
  and solves of neighbouring problems (a worker keeps one solver for many
  samples).
- :class:`AMGKrylov` ("amg"): pyamg smoothed aggregation with the rigid-body
  near-null space as a GMRES preconditioner, its hierarchy likewise reused
  until the iteration count grows.

The symbolic work is done once per sparsity pattern (one mesh and set of
Dirichlet dofs): the METIS nested-dissection ordering for SuperLU, the whole
analysis phase (ordering and symbolic factorisation) for PARDISO
(:mod:`lvuq.mechanics.pardiso`). :func:`choose_linear_solver` gives the
measured fastest per element and size ("auto" in :func:`make_linear_solver`);
the measurements are ``benchmarks/bench_linear_solvers.py``.
"""

from __future__ import annotations

import logging
import os
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lvuq.errors import InputError, did_you_mean
from lvuq.fem.ordering import OrderedFactor as _Factor
from lvuq.fem.ordering import nested_dissection

__all__ = [
    "LinearSolver", "DirectLU", "ReusedLU", "AMGKrylov", "make_linear_solver", "choose_linear_solver",
    "rigid_body_modes", "nested_dissection",
]

log = logging.getLogger(__name__)


def rigid_body_modes(points: np.ndarray) -> np.ndarray:
    """The 6 rigid-body displacement modes at nodes (n, 3) as an (3 n, 6) array (interleaved dofs)."""
    x = points - points.mean(axis=0)
    n = x.shape[0]
    B = np.zeros((n, 3, 6))
    B[:, 0, 0] = B[:, 1, 1] = B[:, 2, 2] = 1.0
    B[:, 0, 3], B[:, 1, 3] = -x[:, 1], x[:, 0]
    B[:, 1, 4], B[:, 2, 4] = -x[:, 2], x[:, 1]
    B[:, 0, 5], B[:, 2, 5] = x[:, 2], -x[:, 0]
    return B.reshape(3 * n, 6)


class LinearSolver:
    """Base class: counts solves and time."""

    name = "base"

    def __init__(self) -> None:
        self.stats = {"solves": 0, "factorizations": 0, "krylov_iterations": 0, "seconds": 0.0}
        self.near_null: np.ndarray | None = None
        self._key: tuple | None = None

    def bind(self, problem) -> None:
        """Attach to a problem (its free dofs); keeps reusable state if the free dofs are the same."""
        key = (problem.n_dofs, problem.free.size, hash(problem.free.tobytes()))
        if key != self._key:
            self.reset()
            self._key = key
        self.near_null = rigid_body_modes(problem.space.node_points)[problem.free]

    def reset(self) -> None:
        """Forget any factorisation or hierarchy."""

    def stale(self) -> None:
        """Build new factors (or a new hierarchy) at the next system, keeping the symbolic work.

        For matrices that moved far from the ones factored, e.g. the same
        pattern on moved vertices (a shape study's next sample): fresh factors
        then cost less than the GMRES iterations stale ones would need.
        """
        self.reset()

    def solve(self, A: sp.csr_matrix, b: np.ndarray, rtol: float | None = None) -> np.ndarray:
        """Solve ``A x = b``; ``rtol`` (iterative solvers) overrides the default relative tolerance."""
        t0 = time.perf_counter()
        x = self._solve(A, b, self.rtol if rtol is None else max(rtol, self.rtol))
        self.stats["solves"] += 1
        self.stats["seconds"] += time.perf_counter() - t0
        return x

    rtol = 0.0

    def _solve(self, A, b, rtol):  # pragma: no cover - abstract
        raise NotImplementedError


class _PardisoFactor:
    """The current factors of one :class:`~lvuq.mechanics.pardiso.Pardiso` handle (analysis kept per pattern).

    ``exact`` is False when the factors are those of another matrix (the
    symmetric part), usable only as a preconditioner.
    """

    def __init__(self, handle, A: sp.csr_matrix, exact: bool = True):
        self.shape = A.shape
        self.handle = handle
        self.exact = exact
        handle.factor(A)

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.handle.solve(b)


def _pardiso_backend() -> str:
    from lvuq.mechanics import pardiso

    return "pardiso" if pardiso.available() else "superlu"


class _Ordered(LinearSolver):
    """A direct factorisation whose symbolic part is kept for the (fixed) sparsity pattern.

    ``backend="superlu"``: SuperLU on the METIS nested-dissection ordering,
    computed once per pattern; ``backend="pardiso"``: MKL PARDISO, whose
    analysis (METIS ordering and symbolic factorisation) runs once per
    pattern and only the numerical factorisation per matrix.
    """

    ordering = "metis"
    backend = "superlu"
    _handle = _chol = _ldl = _sym = None  # PARDISO handles (LU; Cholesky, LDL^T of the symmetric part), its map
    _sym_failed = False
    _chol_failed = False  # a Cholesky factorisation failed in this solve: LDL^T until the next bind
    single = False  # "pardiso-sym": the Cholesky / LDL^T factors in single precision
    single_rate = 0.1  # residual reduction per GMRES iteration on fresh single-precision factors above which double is used

    def reset(self) -> None:
        self._perm_key = None
        self._perm = None
        self._sym = None
        self._sym_failed = False

    def bind(self, problem) -> None:
        super().bind(problem)
        self._chol_failed = False  # every solve tries Cholesky first

    def stale(self) -> None:
        """Nothing to forget: a direct solver factors every matrix (the ordering and analysis are kept)."""

    def _to_double(self) -> None:
        """Single-precision factors too coarse for these tangents (e.g. a nearly incompressible material):
        double precision from the next factorisation on."""
        log.info("single-precision factors too coarse or failed; double precision from now on")
        self.single, self._chol, self._ldl, self._lu = False, None, None, None
        self._chol_failed = False  # a single-precision Cholesky may have failed for want of precision

    def _factor_of(self, A: sp.csr_matrix, exact: bool = False):
        """Factors of ``A`` (or, backend ``"pardiso-sym"`` unless ``exact``, of its symmetric part)."""
        self.stats["factorizations"] += 1
        if self.backend.startswith("pardiso"):
            from lvuq.mechanics.pardiso import Pardiso, PardisoError, SymmetricPart

            if not A.has_sorted_indices:
                A = A.sorted_indices()
            if self.backend == "pardiso-sym" and not exact and not self._sym_failed:
                try:
                    sym = self._sym
                    if sym is None or sym.key[:2] != (A.shape, A.nnz):
                        self._sym = sym = SymmetricPart(A)
                    while True:  # a failed single-precision factorisation is tried once more in double precision
                        try:
                            return self._symmetric_factor(sym(A))
                        except PardisoError:
                            if not self.single:
                                raise
                            self._to_double()
                except (PardisoError, ValueError) as exc:  # singular (or no symmetric pattern): LU from now on
                    log.info("PARDISO LDL^T of the symmetric part failed (%s); using LU", exc)
                    self._sym_failed = True
            if self._handle is None:
                self._handle = Pardiso()
            return _PardisoFactor(self._handle, A)
        key = (A.shape, A.nnz)
        if getattr(self, "_perm_key", None) != key:
            self._perm = nested_dissection(A) if self.ordering == "metis" else None
            self._perm_key = key
        return _Factor(A, self._perm)

    def _symmetric_factor(self, S: sp.csr_matrix) -> _PardisoFactor:
        """PARDISO's Cholesky factors of the symmetric part ``S`` (upper triangle), or its LDL^T factors.

        The symmetric part of a tangent under pressure is indefinite away from
        the loaded state (u = 0 at a load factor > 0 and the first Newton
        iterations of a cold solve: lv-medium P1 has eigenvalues down to -4e-3
        there), where Cholesky fails; the symmetric-indefinite factorisation
        (mtype -2, Bunch-Kaufman pivoting) then serves as the preconditioner
        for the rest of the solve, and the next solve tries Cholesky again
        (cheaper and, on the Land beam in single precision, a better
        preconditioner: 209 vs 240 GMRES iterations). Before, the first failure
        switched the solver to LU for good.
        """
        from lvuq.mechanics.pardiso import Pardiso, PardisoError

        if not self._chol_failed:
            if self._chol is None:
                self._chol = Pardiso(mtype=2, single=self.single)
            try:
                return _PardisoFactor(self._chol, S, exact=False)
            except PardisoError as exc:
                log.debug("PARDISO Cholesky of the symmetric part failed (%s); LDL^T for this solve", exc)
                self._chol_failed = True
        if self._ldl is None:
            self._ldl = Pardiso(mtype=-2, single=self.single)
        return _PardisoFactor(self._ldl, S, exact=False)


def _check_backend(backend: str) -> str:
    if backend not in ("superlu", "pardiso", "pardiso-sym"):
        raise InputError(f"linear solver backend {backend!r} not known; allowed: superlu, pardiso, pardiso-sym")
    if backend.startswith("pardiso"):
        from lvuq.mechanics import pardiso

        if not pardiso.available():
            raise InputError("linear solver backend 'pardiso' needs MKL (pip install mkl): libmkl_rt not found")
    return backend


class DirectLU(_Ordered):
    """SuperLU factorisation of every matrix (METIS ordering when pymetis is installed)."""

    name = "lu"

    def __init__(self, ordering: str = "metis", backend: str = "superlu"):
        super().__init__()
        self.ordering = ordering
        self.backend = _check_backend(backend)
        self.name = "lu" if backend == "superlu" else "pardiso"

    def _solve(self, A, b, rtol):
        return self._factor_of(A, exact=True).solve(b)


class _Counter:
    def __init__(self) -> None:
        self.n = 0

    def __call__(self, _):
        self.n += 1


class ReusedLU(_Ordered):
    """GMRES preconditioned by the LU factors of an earlier matrix.

    The factors are kept while they pay: the matrix is refactored before the
    next system when the last GMRES needed more than ``refactor_after``
    iterations or, with ``balance``, when the GMRES time spent on these
    factors beyond what fresh ones would need (``fresh_iterations`` per
    solve), summed since they were made, exceeds the factorisation time
    (CPU times of the calling thread; so a cheap factorisation, PARDISO's on
    a small mesh, is redone sooner than an expensive one, and slowly
    degrading factors are replaced once they have cost a factorisation).

    Parameters
    ----------
    rtol
        Smallest relative residual tolerance of GMRES (Newton passes its own, larger, forcing term).
    refactor_after
        Refactor before the next system when GMRES needed more iterations than this.
    max_krylov
        GMRES iterations allowed before giving up on the old factors (the
        current matrix is then factored and solved directly).
    ordering
        ``"metis"`` (nested dissection, needs pymetis) or ``"mmd"`` (SuperLU's own); SuperLU only.
    backend
        ``"superlu"``, ``"pardiso"`` (MKL, :mod:`lvuq.mechanics.pardiso`) or
        ``"pardiso-sym"``: Cholesky factors of the symmetric part
        ``(A + A^T) / 2`` as the preconditioner (half the flops of LU; the
        tangent's non-symmetric part, from the follower pressure, is small),
        its symmetric-indefinite LDL^T factors for the rest of a solve in
        which it was not positive definite (:meth:`_symmetric_factor`), LU
        when that fails too. GMRES is
        preconditioned from the right (:func:`~lvuq.mechanics.krylov.right_gmres`),
        so it stops on the true residual; a GMRES failure on stale factors is
        answered by fresh factors, on fresh ones by an exact LU of the
        current matrix.
    balance
        Also refactor when the summed excess GMRES time exceeds ``balance``
        times the last numerical factorisation (0: never). Measured
        (``benchmarks/bench_solve.py``): 2 takes the lv-medium P1 cold solve
        from 123 to 78-80 GMRES iterations (1: 55, with a third
        factorisation) and leaves the Land beam as it was (7-8
        factorisations, ~200 iterations); 1 made the beam refactor 12 times,
        need ~300 iterations and cut 2 load steps, 3 ~380 iterations.
    single
        ``"pardiso-sym"`` only: single-precision factors (half the
        memory and about half the time of factorisation and substitution),
        double precision from the first fresh factorisation on which GMRES
        reduced the residual by less than ``1 / single_rate`` (10) per
        iteration, or failed.
    """

    name = "lu-reuse"
    fresh_iterations = 2  # GMRES iterations fresh factors need (measured: 1-3 on the LV and beam tangents)

    def __init__(self, rtol: float = 1e-12, refactor_after: int = 30, max_krylov: int = 40, ordering: str = "metis",
                 backend: str = "superlu", balance: float = 2.0, single: bool = False):
        super().__init__()
        self.single = bool(single)
        self.rtol, self.refactor_after, self.max_krylov = rtol, refactor_after, max_krylov
        self.ordering = ordering
        self.backend = _check_backend(backend)
        self.balance = float(balance)
        self.name = {"superlu": "lu-reuse", "pardiso": "pardiso-reuse", "pardiso-sym": "pardiso-sym"}[backend]
        if self.single:
            if backend != "pardiso-sym":
                raise InputError(f"linear solver {self.name!r}: single-precision factors only with 'pardiso-sym'")
            self.name = "pardiso-sym-single"
        self._lu = None
        self._fresh = False
        self._factor_seconds = np.inf
        self._excess = 0.0

    def reset(self) -> None:
        super().reset()
        self._lu = None

    def stale(self) -> None:
        self._lu = None  # the ordering, PARDISO's analysis and the symmetric-part map are kept

    def _factor(self, A, exact: bool = False):
        # The refactoring decisions compare CPU times of this thread (time.thread_time): wall times on a
        # loaded machine include the time the process waited, which made one cold solve keep its first
        # factors for 179 GMRES iterations when a factorisation happened to wait.
        t0 = time.thread_time()
        self._lu = self._factor_of(A, exact)
        # the numerical factorisation alone (PARDISO's analysis runs once per pattern and is not redone)
        handle = getattr(self._lu, "handle", None)
        self._factor_seconds = handle.factor_seconds if handle is not None else time.thread_time() - t0
        self._fresh = True  # the factors are those of this very matrix (or its symmetric part)
        self._excess = 0.0  # GMRES seconds on these factors beyond what fresh ones would need

    def _gmres(self, A, b, rtol):
        from lvuq.mechanics.krylov import right_gmres

        x, info, n, relres = right_gmres(A.dot, self._lu.solve, b, rtol, restart=self.max_krylov, cycles=1)
        self.stats["krylov_iterations"] += n
        return x, info, n, relres

    def _solve(self, A, b, rtol):
        if self._lu is None or self._lu.shape != A.shape:
            self._factor(A)
            if getattr(self._lu, "exact", True):
                return self._lu.solve(b)
        t0 = time.thread_time()
        x, info, n, relres = self._gmres(A, b, rtol)
        for retry in ("stale", "single"):
            if info == 0:
                break
            if retry == "stale" and self._fresh or retry == "single" and not self.single:
                continue
            log.debug("GMRES did not converge in %d iterations on %s factors; refactoring", n, retry)
            if retry == "single":
                self._to_double()
            self._factor(A)
            if getattr(self._lu, "exact", True):
                return self._lu.solve(b)
            t0 = time.thread_time()
            x, info, n, relres = self._gmres(A, b, rtol)
        if info != 0:
            log.debug("fresh factors of the symmetric part: GMRES did not converge in %d iterations; LU", n)
            self._factor(A, exact=True)
            return self._lu.solve(b)
        rate = relres ** (1.0 / n) if n and relres > 0 else 0.0  # residual reduction per GMRES iteration
        if self._fresh and self.single and rate > self.single_rate:
            self._to_double()  # from the next factorisation on
        self._fresh = False
        self._excess += (time.thread_time() - t0) * max(n - self.fresh_iterations, 0) / max(n, 1)
        if n > self.refactor_after or (self.balance and self._excess > self.balance * self._factor_seconds):
            self._lu = None  # refactor at the next system
        return x


class AMGKrylov(LinearSolver):
    """GMRES with a pyamg smoothed-aggregation preconditioner (rigid-body near-null space).

    Parameters
    ----------
    rtol
        Smallest relative residual tolerance of GMRES (Newton passes its own, larger, forcing term).
    rebuild_after
        Rebuild the hierarchy when GMRES needs more iterations than this.
    """

    name = "amg"

    def __init__(self, rtol: float = 1e-12, rebuild_after: int = 25, maxiter: int = 200):
        super().__init__()
        self.rtol, self.rebuild_after, self.maxiter = rtol, rebuild_after, maxiter
        self._ml = None

    def reset(self) -> None:
        self._ml = None

    def _build(self, A):
        import pyamg

        B = self.near_null if self.near_null is not None and self.near_null.shape[0] == A.shape[0] else None
        self._ml = pyamg.smoothed_aggregation_solver(A, B=B, coarse_solver="splu", max_coarse=300)
        self._M = self._ml.aspreconditioner(cycle="V")
        self.stats["factorizations"] += 1

    def _solve(self, A, b, rtol):
        if self._ml is None or self._ml.levels[0].A.shape != A.shape:
            self._build(A)
        count = _Counter()
        x, info = spla.gmres(
            A, b, M=self._M, rtol=rtol, atol=0.0, restart=self.maxiter, maxiter=3, callback=count, callback_type="pr_norm"
        )
        self.stats["krylov_iterations"] += count.n
        if info != 0:
            self._build(A)
            x, info = spla.gmres(A, b, M=self._M, rtol=rtol, atol=0.0, restart=self.maxiter, maxiter=3)
            if info != 0:
                log.warning("AMG-GMRES did not converge; falling back to LU")
                return _Factor(A, nested_dissection(A)).solve(b)
        elif count.n > self.rebuild_after:
            self._ml = None  # rebuild for the next system
        return x


_SOLVERS = {
    "lu": DirectLU,
    "lu-reuse": ReusedLU,
    "amg": AMGKrylov,
    "pardiso": lambda **o: DirectLU(backend="pardiso", **o),
    "pardiso-reuse": lambda **o: ReusedLU(backend="pardiso", **o),
    "pardiso-sym": lambda **o: ReusedLU(backend="pardiso-sym", **o),
    "pardiso-sym-single": lambda **o: ReusedLU(backend="pardiso-sym", single=True, **o),
}


def choose_linear_solver(element: str = "P1", n_dofs: int = 0) -> str:
    """The measured fastest linear solver for an element and problem size (a name for :func:`make_linear_solver`).

    With MKL: ``"pardiso-sym-single"``: right-preconditioned GMRES
    (:mod:`lvuq.mechanics.krylov`) with PARDISO's Cholesky factors, in single
    precision, of the symmetric part of a recent tangent (LDL^T in a solve
    where it is indefinite, as at the start of a cold solve), kept across
    Newton iterations, load steps and samples while that is cheaper than
    refactoring (analysis once per mesh and factorisation type; LU instead if
    both fail). The follower pressure's non-symmetric part is so
    small that GMRES needs one or two iterations with fresh factors; the
    Cholesky factorisation costs 0.45-0.55 of PARDISO's LU (LDL^T 5-15% more), which itself is
    2.2-5x faster than SuperLU. Single-precision factors: factorisation 1.9x,
    substitution 1.8x faster on lv-medium P2 (Intel Xeon), the same GMRES
    iterations; on an AMD EPYC a Model A sweep on lv-medium P1 costs 16-43%
    less CPU per sample than with double-precision factors (on the Intel Xeon
    P1 was the same either way). Double precision from the first fresh
    factorisation on which GMRES gains less than a digit per iteration.
    Without MKL: ``"lu-reuse"`` (SuperLU on a METIS ordering, the
    same reuse). ``LVUQ_LINEAR_SOLVER`` (a name of :func:`make_linear_solver`)
    replaces this choice wherever ``"auto"`` is asked for. AMG-GMRES lost on every case: the tangents near full load
    (stiff fibre direction, near-incompressibility) need hundreds of Krylov
    iterations. Numbers: README, Benchmarks; ``benchmarks/bench_linear_solvers.py``.

    Parameters
    ----------
    element
        ``"P1"`` or ``"P2"``.
    n_dofs
        Number of dofs of the problem (all of them).

    Examples
    --------
    >>> choose_linear_solver("P2", 20_121) in ("pardiso-sym-single", "lu-reuse")
    True
    """
    if element not in ("P1", "P2"):
        raise InputError(f"choose_linear_solver: element {element!r} not known; allowed: P1, P2")
    if _pardiso_backend() != "pardiso":
        return "lu-reuse"
    return "pardiso-sym-single"


def make_linear_solver(name: str = "auto", *, element: str = "P1", n_dofs: int = 0, **options) -> LinearSolver:
    """A linear solver by name: ``"auto"`` (default: :func:`choose_linear_solver` for ``element`` and
    ``n_dofs``), ``"pardiso-sym"``, ``"pardiso-sym-single"``, ``"pardiso-reuse"``, ``"pardiso"``,
    ``"lu-reuse"``, ``"lu"`` or ``"amg"``; ``"auto"`` is ``$LVUQ_LINEAR_SOLVER`` where that is set."""
    if name == "auto":
        pinned = os.environ.get("LVUQ_LINEAR_SOLVER", "auto") or "auto"
        if pinned != "auto" and pinned not in _SOLVERS:
            raise InputError(f"LVUQ_LINEAR_SOLVER={pinned!r}: linear solver not known; "
                             f"{did_you_mean(pinned, ['auto', *_SOLVERS])}")
        name = choose_linear_solver(element, n_dofs) if pinned == "auto" else pinned
    if name not in _SOLVERS:
        raise InputError(f"linear solver {name!r} not known; {did_you_mean(name, ['auto', *_SOLVERS])}")
    return _SOLVERS[name](**options)
