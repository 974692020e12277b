"""Linear solvers: every backend solves the Newton tangent; PARDISO's analysis is done once per pattern."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lvuq.errors import InputError
from lvuq.fem.generate import box
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, solve
from lvuq.mechanics import pardiso
from lvuq.mechanics.linsolve import choose_linear_solver, make_linear_solver

needs_mkl = pytest.mark.skipif(not pardiso.available(), reason="MKL (libmkl_rt) not installed")
AXES = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
ALL = ["lu", "lu-reuse", "amg"] + (
    ["pardiso", "pardiso-reuse", "pardiso-sym", "pardiso-sym-single"] if pardiso.available() else [])


def beam(K: float = 100.0, element: str = "P2") -> MechanicsProblem:
    mesh = box(10, 2, 2, lengths=(10.0, 1.0, 1.0))
    material = Guccione(C=2.0, K=K, bff=8.0, bxx=2.0, bfx=4.0)
    return MechanicsProblem(mesh, material, AXES, element, [Dirichlet("LEFT"), Pressure("BOTTOM", 0.004)])


@pytest.fixture(scope="module")
def loaded():
    """A tangent with a follower pressure at a large deflection (non-symmetric values), and its right-hand side."""
    pb = beam()
    sol = solve(pb, load_steps=5)
    assert sol.converged, sol.reason
    A = pb.jacobian(sol.u, 1.0, pb.free)
    b = -pb.residual(pb.apply_dirichlet(np.zeros(pb.n_dofs), 1.0), 1.0)[pb.free]
    return pb, A, b, sol.u


def test_tangent_is_nonsymmetric_with_symmetric_pattern(loaded):
    _, A, _, _ = loaded
    asym = abs(A - A.T).max() / abs(A).max()
    assert asym > 1e-8  # follower pressure: PARDISO must not be given a symmetric type
    P = (A != 0).astype(int)
    assert (P - P.T).nnz == 0  # structurally symmetric: mtype 1


@pytest.mark.parametrize("name", ALL)
def test_every_solver_solves_the_loaded_tangent(loaded, name):
    pb, A, b, _ = loaded
    solver = make_linear_solver(name)
    solver.bind(pb)
    x_ref = spla.spsolve(A.tocsc(), b)
    for _ in range(2):  # the second solve reuses the ordering / analysis / factors / hierarchy
        x = solver.solve(A, b, 1e-10)
        assert np.linalg.norm(A @ x - b) <= 1e-9 * np.linalg.norm(b)
        assert np.abs(x - x_ref).max() <= 1e-6 * np.abs(x_ref).max()


@needs_mkl
def test_pardiso_analysis_once_per_pattern():
    rng = np.random.default_rng(3)
    n = 60
    pattern = sp.random(n, n, density=0.08, random_state=rng) + sp.eye(n)
    pattern = ((pattern + pattern.T) != 0).astype(float).tocsr()
    handle = pardiso.Pardiso()
    for k in range(3):  # same pattern, new non-symmetric values
        A = pattern.copy()
        A.data = rng.uniform(-1.0, 1.0, A.nnz)
        A = A + sp.eye(n) * 10.0
        A = A.tocsr()
        A.sort_indices()
        b = rng.standard_normal(n)
        handle.factor(A)
        np.testing.assert_allclose(handle.solve(b), spla.spsolve(A.tocsc(), b), rtol=1e-10, atol=1e-12)
    assert (handle.analyses, handle.factorizations) == (1, 3)
    other = (sp.eye(n) * 2.0).tocsr()  # a new pattern: a new analysis
    handle.factor(other)
    np.testing.assert_allclose(handle.solve(np.ones(n)), 0.5)
    assert handle.analyses == 2
    B = np.ones((n, 2))
    assert handle.solve(B).shape == (n, 2)


@needs_mkl
def test_pardiso_ordering_cached_per_pattern_in_process_and_on_disk(tmp_path, monkeypatch):
    """The fill-reducing permutation of a pattern is computed once: a second handle (this process, or a new
    one through the disk cache) reuses it and gets the same solution; a damaged file is recomputed."""
    monkeypatch.setenv("LVUQ_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(pardiso, "_PERMS", {})
    A = sp.random(300, 300, density=0.02, random_state=np.random.default_rng(5))
    A = (A + A.T + sp.eye(300) * 10.0).tocsr()
    A.sort_indices()
    b = np.arange(300.0)
    x = {}
    for k in range(3):
        handle = pardiso.Pardiso(mtype=2 if k < 2 else -2)  # Cholesky twice, then LDL^T: one ordering
        handle.factor(sp.triu(A, format="csr"))
        x[k] = handle.solve(b)
        assert handle.ordering_reused == (k > 0)
        if k == 0:
            files = list((tmp_path / "pardiso").glob("*.npy"))
            assert len(files) == 1
            perm = np.load(files[0])
            assert np.array_equal(np.sort(perm), np.arange(300))
            pardiso._PERMS.clear()  # as a new process: from the disk
    np.testing.assert_allclose(x[1], x[0], rtol=0, atol=0)
    np.testing.assert_allclose(x[2], spla.spsolve(A.tocsc(), b), rtol=1e-10)
    files[0].write_bytes(b"not a permutation")
    pardiso._PERMS.clear()
    handle = pardiso.Pardiso(mtype=2)
    handle.factor(sp.triu(A, format="csr"))
    assert not handle.ordering_reused
    np.testing.assert_allclose(handle.solve(b), x[0], rtol=0, atol=0)
    assert np.array_equal(np.load(files[0]), perm)  # rewritten
    monkeypatch.setenv("LVUQ_CACHE_DIR", "off")
    pardiso._PERMS.clear()
    assert pardiso._perm_dir() is None
    handle = pardiso.Pardiso(mtype=2)
    handle.factor(sp.triu(A, format="csr"))
    assert not handle.ordering_reused


@needs_mkl
def test_indefinite_symmetric_part_is_factored_without_lu():
    """The symmetric part's Cholesky factors precondition GMRES, its LDL^T (symmetric indefinite) ones when
    it is indefinite (the first tangents of a cold solve under pressure): no fallback to LU."""
    b = np.arange(1.0, 5.0)
    for d1 in (-2.0, 2.0):  # indefinite, positive definite
        A = (sp.diags([4.0, d1, 3.0, 5.0]) + sp.csr_matrix(([0.5, -0.5], ([0, 1], [1, 0])), shape=(4, 4))).tocsr()
        A.sort_indices()
        solver = make_linear_solver("pardiso-sym")
        x = solver.solve(A, b, 1e-12)  # non-symmetric: GMRES on the LDL^T factors of the symmetric part
        np.testing.assert_allclose(A @ x, b, atol=1e-10)
        assert not solver._sym_failed and solver._handle is None and solver.stats["krylov_iterations"] >= 1
        if d1 < 0:  # Cholesky failed: the LDL^T factors
            assert solver._chol_failed and solver._ldl.factorizations == 1
        else:
            assert solver._chol.factorizations == 1 and solver._ldl is None


@needs_mkl
def test_lv_cold_solve_keeps_symmetric_factors():
    """A cold LV solve (u = 0 under pressure: indefinite symmetric part) never needs the LU handle."""
    from lvuq.lv.model import LVForwardMap, model_a_means

    fm = LVForwardMap(Path(__file__).resolve().parents[1] / "meshes" / "lv-coarse.msh", element="P1",
                      linear_solver="pardiso-sym")
    res = fm.solve(model_a_means())
    assert res.converged
    assert fm.linear_solver._handle is None and not fm.linear_solver._sym_failed


@needs_mkl
@pytest.mark.parametrize("name", ["pardiso-reuse", "pardiso-sym", "pardiso-sym-single"])
def test_pardiso_reuse_keeps_analysis_and_factors_across_samples(name):
    pb = beam()
    solver = make_linear_solver(name)
    first = solve(pb, load_steps=5, linear_solver=solver)
    assert first.converged
    assert first.linear_stats["factorizations"] < first.linear_stats["solves"]
    # a neighbouring sample (new problem object, same mesh and Dirichlet dofs) from the first solution
    near = MechanicsProblem(pb.mesh, Guccione(C=2.1, K=95.0, bff=8.2, bxx=2.0, bfx=4.0), AXES, "P2",
                            [Dirichlet("LEFT"), Pressure("BOTTOM", 0.004)], space=pb.space)
    second = solve(near, u0=first.u, linear_solver=solver)
    assert second.converged and second.warm_start == "used"
    handle = solver._chol if name.startswith("pardiso-sym") else solver._handle
    assert handle.analyses == 1  # one analysis for the mesh, over all Newton iterations and both samples
    ref = solve(near, load_steps=5, linear_solver="lu")
    assert np.abs(second.u - ref.u).max() < 1e-6 * np.abs(ref.u).max()


def test_choose_and_names():
    for element in ("P1", "P2"):
        for n in (3_000, 20_000, 100_000):
            name = choose_linear_solver(element, n)
            assert name == ("pardiso-sym-single" if pardiso.available() else "lu-reuse")
            assert make_linear_solver(element=element, n_dofs=n).name == name
    with pytest.raises(InputError, match="did you mean 'pardiso'"):
        make_linear_solver("pardsio")
    with pytest.raises(InputError, match="allowed: P1, P2"):
        choose_linear_solver("Q1")
    with pytest.raises(InputError, match="backend"):
        make_linear_solver("lu", backend="mumps")
    with pytest.raises(InputError, match="single-precision factors only with 'pardiso-sym'"):
        make_linear_solver("lu-reuse", single=True)


def test_lvuq_linear_solver_pins_what_auto_chooses(monkeypatch):
    monkeypatch.setenv("LVUQ_LINEAR_SOLVER", "lu-reuse")
    assert make_linear_solver(element="P1").name == "lu-reuse"
    assert make_linear_solver("lu").name == "lu"  # a solver asked for by name is not replaced
    monkeypatch.setenv("LVUQ_LINEAR_SOLVER", "auto")
    assert make_linear_solver(element="P1").name == choose_linear_solver("P1")
    monkeypatch.setenv("LVUQ_LINEAR_SOLVER", "pardso")
    with pytest.raises(InputError, match=r"LVUQ_LINEAR_SOLVER='pardso': linear solver not known; did you mean"):
        make_linear_solver(element="P1")


@needs_mkl
def test_single_precision_factors_solve_to_double_accuracy(loaded):
    """Single-precision Cholesky factors precondition GMRES to the same accuracy as double ones."""
    _, A, b, _ = loaded
    A = A.tocsr()
    A.sort_indices()
    x_ref = spla.spsolve(A.tocsc(), b)
    for name in ("pardiso-sym", "pardiso-sym-single"):
        solver = make_linear_solver(name)
        x = solver.solve(A, b, 1e-8)
        assert np.linalg.norm(A @ x - b) <= 1e-8 * np.linalg.norm(b), name
        assert np.abs(x - x_ref).max() <= 1e-8 * np.abs(x_ref).max(), name
    assert solver.single and solver._chol.dtype == np.float32 and solver.stats["krylov_iterations"] >= 2


@needs_mkl
def test_single_precision_falls_back_to_double_when_too_coarse():
    """A tangent whose single-precision factors need many GMRES iterations switches the solver to double."""
    rng = np.random.default_rng(5)
    n = 400
    # SPD with eigenvalues from 1 to 1e8 plus a small non-symmetric part: float32 factors are far off
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    S = (Q * np.logspace(0, 8, n)) @ Q.T
    N = 1e-3 * rng.standard_normal((n, n))
    A = sp.csr_matrix(S + (N - N.T))
    A.sort_indices()
    b = rng.standard_normal(n)
    x_ref = np.linalg.solve(A.toarray(), b)
    solver = make_linear_solver("pardiso-sym-single")
    x = solver.solve(A, b, 1e-6)
    assert np.linalg.norm(A @ x - b) <= 1e-6 * np.linalg.norm(b)
    assert not solver.single  # double precision from now on
    before = solver.stats["krylov_iterations"]
    x = solver.solve(A, b, 1e-6)
    assert solver._chol.dtype == np.float64 and solver.stats["krylov_iterations"] - before <= 3
    assert np.linalg.norm(A @ x - b) <= 1e-6 * np.linalg.norm(b)
    assert np.abs(x - x_ref).max() <= 1e-4 * np.abs(x_ref).max()
