"""Newton and load stepping: quadratic convergence, failure reporting, warm starts."""

import numpy as np
import pytest

from lvuq.errors import ConvergenceError
from lvuq.fem.generate import box, sphere_octant
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, Robin, newton, solve

SYM = [Dirichlet("X0", (0,)), Dirichlet("Y0", (1,)), Dirichlet("Z0", (2,))]


def sphere_problem(material=None, pressure=2.0, element="P1"):
    mesh = sphere_octant(6, 3, 1.0, 1.5) if element == "P1" else sphere_octant(4, 2, 1.0, 1.5)
    fibers = ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    mat = material or Guccione.model_a_mean()
    return MechanicsProblem(mesh, mat, fibers, element, SYM + [Pressure("INNER", pressure), Robin("OUTER", 1.0)])


@pytest.mark.parametrize("linear_solver", ["lu", "lu-reuse", "amg"])
def test_quadratic_convergence_near_solution(linear_solver):
    pb = sphere_problem()
    sol = solve(pb, load_steps=1, linear_solver=linear_solver, rtol=1e-13)
    assert sol.converged, sol.reason
    r = np.array(sol.residual_histories[-1]) / sol.residual_histories[-1][0]
    # pairs in the region of quadratic convergence
    pairs = [(r[k], r[k + 1]) for k in range(len(r) - 1) if 1e-12 < r[k] < 1e-2]
    assert pairs, r
    for rk, rk1 in pairs:
        # order estimate log r_k+1 / log r_k (1 = linear, 2 = quadratic)
        assert rk1 < 1e-13 or np.log(rk1) / np.log(rk) > 1.6, r
    # and well before, the contraction improves step by step
    assert np.all(np.diff(np.log(r[r > 1e-12])) < 0)


def test_newton_raises_with_history():
    pb = sphere_problem()
    u0 = pb.apply_dirichlet(np.zeros(pb.n_dofs), 1.0)
    with pytest.raises(ConvergenceError) as info:
        newton(
            lambda u: pb.residual(u, 1.0),
            lambda u: pb.jacobian(u, 1.0, pb.free),
            u0,
            pb.free,
            lambda A, b, rtol: __import__("scipy.sparse.linalg").sparse.linalg.spsolve(A.tocsc(), b),
            max_iterations=1,
        )
    hist = info.value.history
    assert len(hist.residuals) == 2 and hist.iterations == 1


def test_absurd_load_reports_failure_not_exception():
    mesh = box(2, 2, 2)
    pb = MechanicsProblem(
        mesh,
        Guccione.model_a_mean(),
        ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]),
        "P1",
        [Dirichlet("LEFT"), Pressure("RIGHT", -1e7)],
    )
    sol = solve(pb, load_steps=2, min_step=1e-2, max_iterations=8)
    assert not sol.converged
    assert "load" in sol.reason and sol.load_factor < 1.0
    assert np.all(np.isfinite(sol.u))
    assert sol.failed_steps >= 1


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_warm_start_from_neighbouring_sample(element):
    base = Guccione.model_a_mean()
    sol0 = solve(sphere_problem(base, element=element))
    assert sol0.converged
    near = Guccione(C=base.C * 1.05, K=base.K * 0.95, bff=base.bff * 1.05, bxx=base.bxx, bfx=base.bfx * 0.95)
    pb = sphere_problem(near, element=element)
    warm = solve(pb, u0=sol0.u)
    cold = solve(pb)
    assert warm.converged and cold.converged
    assert warm.warm_start == "used" and warm.load_factors == [1.0]
    assert warm.total_iterations <= 4 < cold.total_iterations
    assert np.abs(warm.u - cold.u).max() < 1e-8 * np.abs(cold.u).max()


def test_a_warm_start_full_steps_cannot_take_converges_damped_to_the_same_solution():
    """Twice the solution as a start: full Newton steps fail from it, the backtracking attempt does not."""
    pb = sphere_problem()
    cold = solve(pb)
    sol = solve(pb, u0=2.0 * cold.u)
    assert sol.converged and sol.warm_start == "damped" and sol.load_factors == [1.0]
    assert np.abs(sol.u - cold.u).max() < 1e-8 * np.abs(cold.u).max()


def test_backtracking_halves_only_updates_that_raise_the_residual():
    """arctan(u) = 0 from u = 1.5: full Newton steps overshoot further each time and fail; halving the ones
    that raise |r| converges, and from u = 0.3 (full steps converge) the iterates are those of plain Newton."""
    def jacobian(u):
        return np.array([[1.0 / (1.0 + u[0] ** 2)]])

    def linear_solve(A, b, rtol):
        return b / A[0, 0]

    free = np.array([0])
    with pytest.raises(ConvergenceError):
        newton(np.arctan, jacobian, np.array([1.5]), free, linear_solve, reference=1.0)
    u, hist = newton(np.arctan, jacobian, np.array([1.5]), free, linear_solve, reference=1.0, backtrack=6)
    assert abs(u[0]) < 1e-9
    assert np.all(np.diff(hist.residuals) < 0)  # every accepted update lowered the residual
    damped = newton(np.arctan, jacobian, np.array([0.3]), free, linear_solve, reference=1.0, backtrack=6)[1]
    plain = newton(np.arctan, jacobian, np.array([0.3]), free, linear_solve, reference=1.0)[1]
    assert damped.residuals == plain.residuals and damped.increments == plain.increments


def test_failed_warm_start_falls_back_and_careful_mode():
    pb = sphere_problem()
    bad = np.full(pb.n_dofs, -5.0)  # inverts every cell
    sol = solve(pb, u0=bad)
    assert sol.converged and sol.warm_start == "failed"
    careful = solve(pb, careful=True)
    assert careful.converged
    assert careful.load_factors[0] < sol.load_factors[0]
    assert np.abs(careful.u - sol.u).max() < 1e-6 * np.abs(sol.u).max()


def test_singular_tangent_is_a_convergence_failure_not_a_traceback():
    """A problem without any support has a singular tangent: solve reports it."""
    from lvuq.fem.generate import box
    from lvuq.mechanics import Guccione, MechanicsProblem, Pressure, solve

    mesh = box(2, 2, 2)
    axes = ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])
    problem = MechanicsProblem(mesh, Guccione.model_a_mean(), axes, "P1", [Pressure("TOP", 0.1)])
    sol = solve(problem, load_steps=1, linear_solver="lu", max_iterations=3)
    assert not sol.converged
    assert sol.reason


def stiff_beam(element="P2", K=1000.0):
    """Land et al. problem 1 with a stiff penalty on a distorted (unstructured-like) mesh."""
    mesh = box(8, 2, 2, lengths=(10.0, 1.0, 1.0), distort=0.3, rng=1)
    mat = Guccione(C=2.0, K=K, bff=8.0, bxx=2.0, bfx=4.0)
    axes = ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])
    return MechanicsProblem(mesh, mat, axes, element, [Dirichlet("LEFT"), Pressure("BOTTOM", 0.004)])


def test_round_off_floor_makes_impossible_tolerance_reachable():
    """rtol = 1e-15 asks for less than round-off allows: the floor stops Newton, at full load."""
    pb = stiff_beam()
    sol = solve(pb, load_steps=5, rtol=1e-15, atol=0.0, linear_solver="lu")
    assert sol.converged, sol.reason
    assert sol.load_factors[-1] == 1.0
    reference = np.linalg.norm(pb.residual(pb.apply_dirichlet(np.zeros(pb.n_dofs)), 1.0)[pb.free])
    assert sol.residual_histories[-1][-1] > 1e-15 * reference  # stopped by the floor, not by rtol
    # The floor is realistic: Newton iterated on (no floor, no tolerance) stalls below it,
    # and not more than a factor 100 below it.
    from lvuq.mechanics.linsolve import make_linear_solver

    lin = make_linear_solver("lu")
    lin.bind(pb)
    with pytest.raises(ConvergenceError) as info:
        newton(lambda v: pb.residual(v, 1.0, magnitude=True), lambda v: pb.jacobian(v, 1.0, pb.free), sol.u, pb.free,
               lin.solve, rtol=0.0, atol=0.0, floor_factor=0.0, max_iterations=3)
    hist = info.value.history
    _, with_floor = newton(lambda v: pb.residual(v, 1.0, magnitude=True), lambda v: pb.jacobian(v, 1.0, pb.free),
                           sol.u, pb.free, lin.solve, rtol=0.0, atol=0.0, max_iterations=3)
    floor = with_floor.floors[-1]
    stalled = np.array(hist.residuals[1:])
    assert np.all(stalled <= floor) and np.all(stalled >= 1e-2 * floor), (stalled, floor)
    assert with_floor.residuals[-1] <= floor


def test_floor_is_recorded_and_same_rule_at_every_step():
    """Tolerances no residual can meet (1e-16) at the intermediate steps and at full load: every step
    stops at its round-off floor, recorded for every residual, and the last floor is the rule of
    lvuq.mechanics.newton evaluated independently at the solution."""
    from lvuq.mechanics.newton import EPS

    pb = sphere_problem()
    sol = solve(pb, load_steps=4, rtol=1e-16, atol=0.0, step_rtol=1e-16, linear_solver="lu")
    assert sol.converged, sol.reason
    assert sol.failed_steps == 0 and len(sol.load_factors) >= 3  # intermediate steps and full load
    assert len(sol.floor_histories) == len(sol.residual_histories) == len(sol.load_factors)
    reference = sol.residual_histories[-1][0]
    for lam, res, floors in zip(sol.load_factors, sol.residual_histories, sol.floor_histories):
        assert len(floors) == len(res) and all(f > 0 for f in floors)
        assert res[-1] <= floors[-1], (lam, res, floors)  # stopped by the floor ...
        assert res[-1] > 1e-16 * lam * reference  # ... not by the tolerance, at every step alike
    r, r_abs = pb.residual(sol.u, 1.0, magnitude=True)
    A = abs(pb.jacobian(sol.u, 1.0, pb.free))
    floor = EPS * (np.linalg.norm(A @ np.abs(sol.u[pb.free])) + np.linalg.norm(r_abs[pb.free]))
    # (Newton's last floor uses the tangent of the previous iterate, equal to this one to ~1e-6)
    assert sol.floor_histories[-1][-1] == pytest.approx(floor, rel=1e-5)


def test_chord_step_saves_a_tangent_and_gives_the_same_solution():
    """The last update reuses the previous tangent when one step is predicted to converge; the converged
    state is the one full Newton reaches (the test of convergence is the same)."""
    from scipy.sparse.linalg import splu

    base = Guccione.model_a_mean()
    start = solve(sphere_problem(base)).u
    near = Guccione(C=base.C * 1.05, K=base.K * 0.95, bff=base.bff * 1.05, bxx=base.bxx, bfx=base.bfx * 0.95)
    pb = sphere_problem(near)
    out = {}
    for chord in (0.3, 0.0):
        calls = []

        def jacobian(u):
            calls.append(1)
            return pb.jacobian(u, 1.0, pb.free)

        u, hist = newton(lambda u: pb.residual(u, 1.0), jacobian, start, pb.free,
                         lambda A, b, rtol: splu(A.tocsc()).solve(b), chord=chord)
        out[chord] = (u, hist, len(calls))
    (u1, h1, n1), (u0, h0, n0) = out[0.3], out[0.0]
    assert h0.chord_steps == 0 and n0 == h0.iterations
    assert h1.chord_steps >= 1 and n1 == h1.iterations - h1.chord_steps < n0
    assert h1.iterations <= h0.iterations + 1
    assert np.abs(u1 - u0).max() < 1e-8 * np.abs(u0).max()


def test_chord_step_that_raises_the_residual_is_undone():
    """A chord step whose residual is not smaller is taken back and followed by a Newton step from the state
    before it (here the chord solve is made 50x too long on purpose); the record stays that of the kept updates."""
    from scipy.sparse.linalg import splu

    base = Guccione.model_a_mean()
    start = solve(sphere_problem(base)).u
    near = Guccione(C=base.C * 1.05, K=base.K * 0.95, bff=base.bff * 1.05, bxx=base.bxx, bfx=base.bfx * 0.95)
    pb = sphere_problem(near)
    seen = []

    def bad_chord(A, b, rtol):
        x = splu(A.tocsc()).solve(b)
        if seen and seen[-1] is A:  # the same matrix again: a chord step
            x = 50.0 * x
        seen.append(A)
        return x

    u, hist = newton(lambda u: pb.residual(u, 1.0), lambda u: pb.jacobian(u, 1.0, pb.free), start, pb.free,
                     bad_chord)
    ref, _ = newton(lambda u: pb.residual(u, 1.0), lambda u: pb.jacobian(u, 1.0, pb.free), start, pb.free,
                    lambda A, b, rtol: splu(A.tocsc()).solve(b), chord=0.0)
    assert hist.chord_reverted == 1 and hist.chord_steps == 0
    assert len(hist.residuals) == hist.iterations + 1 == len(hist.floors)
    assert np.all(np.diff(np.log(hist.residuals)) < 0)  # the undone step left no trace
    assert np.abs(u - ref).max() < 1e-8 * np.abs(ref).max()
