"""Karhunen-Loeve basis of the random fiber field (lvuq.fibers.kl, SPEC 2.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial import Delaunay

from lvuq.cli import main
from lvuq.errors import InputError
from lvuq.fem.mesh import Mesh, write_mesh
from lvuq.fem.scalar import p1_mass
from lvuq.fibers.kl import (
    compute_kl,
    compute_kl_dense,
    pivoted_cholesky,
    sample_fields,
    squared_exponential,
)
from lvuq.lv.geometry import lv_mesh


def box_mesh(n: int = 300, size=(8.0, 5.0, 2.0), seed: int = 1) -> Mesh:
    """Delaunay mesh of a random point cloud in a box (cm); an asymmetric box
    so that the leading eigenvalues are simple."""
    rng = np.random.default_rng(seed)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pts = np.vstack([corners, rng.uniform(size=(n - 8, 3))]) * np.asarray(size)
    cells = Delaunay(pts).simplices.astype(np.int64)
    x = pts[cells]
    det = np.linalg.det(np.swapaxes(x[:, 1:] - x[:, :1], 1, 2))
    keep = np.abs(det) > 1e-9
    cells, det = cells[keep], det[keep]
    cells[det < 0] = cells[det < 0][:, [0, 2, 1, 3]]
    return Mesh(pts, cells, source="box")


@pytest.fixture(scope="module")
def box():
    return box_mesh()


@pytest.fixture(scope="module")
def lv():
    return lv_mesh("coarse")


def mass(mesh):
    return p1_mass(mesh.points, mesh.cells).toarray()


def test_low_rank_matches_dense_reference(box):
    """Leading eigenvalues to 1e-6 relative, modes up to sign in the M-norm, same n_KL and eps."""
    dense = compute_kl_dense(box, 0.1, 3.0)
    low = compute_kl(box, 0.1, 3.0, tol=1e-12)
    k = dense.n_kl
    assert low.n_kl == k and k >= 5
    lam_d = dense.eigenvalues[:k]
    assert np.all(-np.diff(dense.eigenvalues[: k + 1]) > 1e-2 * dense.eigenvalues[1: k + 1])  # simple
    np.testing.assert_allclose(low.eigenvalues[:k], lam_d, rtol=1e-6)
    M = mass(box)
    for j in range(k):
        a, b = low.modes[:, j], dense.modes[:, j]
        s = np.sign(a @ M @ b)
        diff = a - s * b
        assert np.sqrt(diff @ M @ diff) < 1e-5, j
    np.testing.assert_allclose(low.error_variance, dense.error_variance, atol=1e-8)
    assert low.fraction_below == dense.fraction_below
    # the default tolerance is already accurate to 1e-6 on the retained eigenvalues
    default = compute_kl(box, 0.1, 3.0)
    np.testing.assert_allclose(default.eigenvalues[:k], lam_d, rtol=1e-6)


def test_lv_low_rank_matches_dense_subspaces(lv):
    """On the (nearly axisymmetric) LV: eigenvalues and the spans of clustered modes."""
    dense = compute_kl_dense(lv, 0.5, 3.0)
    low = compute_kl(lv, 0.5, 3.0, tol=1e-12)
    k = low.n_kl
    assert k == dense.n_kl
    np.testing.assert_allclose(low.eigenvalues[:k], dense.eigenvalues[:k], rtol=1e-6)
    M = mass(lv)
    Q = squared_exponential(lv.points, lv.points, 0.5, 3.0)
    lam, phi = scipy.linalg.eigh(M @ Q @ M, M, subset_by_index=[lv.n_vertices - 3 * k, lv.n_vertices - 1])
    lam, phi = lam[::-1], phi[:, ::-1]
    np.testing.assert_allclose(low.eigenvalues[:k], lam[:k], rtol=1e-6)
    for j in range(k):  # the low-rank mode lies in the span of dense modes with close eigenvalues
        near = np.abs(lam - lam[j]) <= 1e-2 * lam[j]
        proj = phi[:, near].T @ M @ low.modes[:, j]
        assert np.linalg.norm(proj) > 1 - 1e-8, j


def test_eigenvalue_error_bounded_by_residual_trace(box):
    """0 <= lambda_k - lambda~_k <= residual * sigma^2 * |D| (mass-weighted trace bound)."""
    dense = compute_kl_dense(box, 0.2, 2.0)
    loose = compute_kl(box, 0.2, 2.0, tol=1e-3)
    r = min(loose.rank, 40)
    gap = dense.eigenvalues[:r] - loose.eigenvalues[:r]
    bound = loose.residual * 0.2**2 * loose.volume
    assert loose.residual <= 1e-3
    assert np.all(gap >= -1e-12 * dense.eigenvalues[0])
    assert np.all(gap <= bound)
    assert gap.max() > 1e-3 * bound  # the bound is not vacuous here


def test_modes_m_orthonormal_and_eigenvalues_decreasing(lv):
    b = compute_kl(lv, 0.1, 3.0)
    M = mass(lv)
    np.testing.assert_allclose(b.modes.T @ M @ b.modes, np.eye(b.n_kl), atol=1e-10)
    assert np.all(np.diff(b.eigenvalues) <= 0)
    assert b.eigenvalues.size == b.rank > b.n_kl
    # sum of all eigenvalues = trace(M Q) - trace(M E), 0 <= trace(M E) <= residual sigma^2 |D|
    trace = np.sum(M * squared_exponential(lv.points, lv.points, 0.1, 3.0))
    assert b.total_variance == pytest.approx(trace, rel=1e-12)
    assert 0 <= trace - b.eigenvalues.sum() <= b.residual * 0.01 * b.volume + 1e-12 * trace


def test_pivoted_cholesky_factor(box):
    Q = squared_exponential(box.points, box.points, 0.3, 2.0)
    w = mass(box).sum(axis=1)
    f = pivoted_cholesky(box.points, 0.3, 2.0, weights=w, tol=1e-6)
    L = f.L
    E = Q - L @ L.T
    assert f.converged and f.residual <= 1e-6
    np.testing.assert_allclose(np.diag(E), f.residual_diagonal, atol=1e-13)
    assert np.all(np.linalg.eigvalsh(E) > -1e-12)  # E is PSD
    assert abs(w @ np.diag(E) / (0.09 * w.sum()) - f.residual) < 1e-12
    # pivot rows form a lower-triangular matrix with the residual's sqrt on the diagonal
    P = L[f.pivots]
    np.testing.assert_array_equal(np.triu(P, 1), 0.0)
    assert np.all(np.diag(P) > 0)
    # storage in small row blocks gives the same factor
    g = pivoted_cholesky(box.points, 0.3, 2.0, weights=w, tol=1e-6, block=7)
    assert len(g.blocks) > 1 and g.offsets()[-1][1] == f.rank
    np.testing.assert_array_equal(g.pivots, f.pivots)
    np.testing.assert_allclose(g.L, L, atol=1e-13)


def test_error_variance_two_ways(lv):
    """eps from modes and eigenvalues = 1 - diag(truncated covariance from the factor) / sigma^2."""
    sigma, length = 0.5, 5.0
    b = compute_kl(lv, sigma, length)
    M = p1_mass(lv.points, lv.cells)
    f = pivoted_cholesky(lv.points, sigma, length, weights=np.asarray(M.sum(axis=1)).ravel(), tol=b.tol)
    L = f.L
    lam, W = scipy.linalg.eigh(L.T @ (M @ L))
    Wn = W[:, ::-1][:, : b.n_kl]  # projector on the leading eigenspace of L^T M L
    trunc_diag = np.einsum("ij,ij->i", L @ Wn, L @ Wn)
    np.testing.assert_allclose(b.error_variance, 1 - trunc_diag / sigma**2, atol=1e-10)
    # all modes: sum lambda phi^2 = diag(L L^T) = sigma^2 - residual diagonal
    full = np.einsum("ij,ij->i", L, L)
    np.testing.assert_allclose(1 - full / sigma**2, f.residual_diagonal / sigma**2, atol=1e-12)
    below = np.mean(b.error_variance < 0.05)
    assert below == b.fraction_below and below > 0.92
    fewer = 1 - np.einsum("ij,ij->i", L @ Wn[:, :-1], L @ Wn[:, :-1]) / sigma**2
    assert np.mean(fewer < 0.05) <= 0.92  # n_kl is the smallest number that works


def test_sampled_covariance_matches_kernel(box):
    sigma, length, n = 0.5, 3.0, 20000
    b = compute_kl(box, sigma, length)
    state = np.random.get_state()
    x = sample_fields(b, n, np.random.default_rng(7))
    assert np.random.get_state()[1].tobytes() == state[1].tobytes()  # global state untouched
    np.testing.assert_array_equal(x, sample_fields(b, n, 7))
    assert x.shape == (n, box.n_vertices)
    emp = x.T @ x / n
    trunc = (b.modes * b.eigenvalues[: b.n_kl]) @ b.modes.T
    d = np.diag(trunc)
    mc = np.sqrt((np.outer(d, d) + trunc**2) / n)  # std of each sample covariance entry
    assert np.max(np.abs(emp - trunc) / mc) < 6.0
    assert np.max(np.abs(x.mean(axis=0)) / np.sqrt(d / n)) < 6.0
    full = squared_exponential(box.points, box.points, sigma, length)
    eps = b.error_variance
    trunc_err = sigma**2 * np.sqrt(np.outer(eps, eps))  # |Q - C_trunc|_ij <= sqrt(e_i e_j)
    assert np.all(np.abs(full - trunc) <= trunc_err + 1e-12)
    assert np.all(np.abs(emp - full) <= trunc_err + 6.0 * mc)


def test_n_kl_decreases_with_length_and_ignores_sigma(lv):
    n = [compute_kl(lv, 0.1, length).n_kl for length in (3.0, 5.0, 10.0)]
    assert n[0] > n[1] > n[2] >= 1
    a, c = compute_kl(lv, 0.1, 5.0), compute_kl(lv, 0.5, 5.0)
    assert a.n_kl == c.n_kl == n[1]
    np.testing.assert_allclose(c.eigenvalues[: c.n_kl], 25 * a.eigenvalues[: a.n_kl], rtol=1e-10)


def test_field_shapes_and_linearity(box):
    b = compute_kl(box, 0.1, 3.0)
    eta = np.random.default_rng(0).standard_normal((4, b.n_kl))
    f = b.field(eta)
    assert f.shape == (4, box.n_vertices)
    np.testing.assert_allclose(f[1], b.field(eta[1]), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(b.field(eta[0] + 2 * eta[1]), f[0] + 2 * f[1], atol=1e-14)
    with pytest.raises(InputError, match="eta"):
        b.field(np.zeros(b.n_kl + 1))


@pytest.mark.parametrize("kwargs, word", [({"sigma": 0.0}, "sigma"), ({"length": -1.0}, "length"),
                                          ({"tol": 2.0}, "tol"), ({"fraction": 1.0}, "fraction")])
def test_bad_parameters(box, kwargs, word):
    args = {"sigma": 0.1, "length": 3.0, **kwargs}
    with pytest.raises(InputError, match=word):
        compute_kl(box, args.pop("sigma"), args.pop("length"), **args)


def test_dense_refuses_large_meshes(box):
    with pytest.raises(InputError, match="at most 100"):
        compute_kl_dense(box, 0.1, 3.0, max_vertices=100)


def test_cli_json(tmp_path, lv, capsys):
    path = tmp_path / "lv.msh"
    write_mesh(lv, path)
    assert main(["kl", str(path), "--sigma", "0.1", "--length", "5", "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ref = compute_kl(lv, 0.1, 5.0)
    assert doc["n_kl"] == ref.n_kl and doc["rank"] == ref.rank
    assert len(doc["eigenvalues"]) == ref.rank
    assert doc["fraction_below_threshold"] > 0.92
    assert doc["error_variance"]["min"] <= doc["error_variance"]["median"] <= doc["error_variance"]["max"]
    assert {"factorisation", "eigen", "total"} <= set(doc["timings"])


@pytest.mark.parametrize("argv, word", [
    (["missing.msh", "--sigma", "0.1", "--length", "3"], "MESH"),
    (["{mesh}", "--sigma", "0", "--length", "3"], "--sigma"),
    (["{mesh}", "--sigma", "0.1", "--length", "-3"], "--length"),
])
def test_cli_bad_input(tmp_path, lv, capsys, argv, word):
    path = tmp_path / "lv.msh"
    write_mesh(lv, path)
    assert main(["kl", *[a.format(mesh=path) for a in argv]]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err


def test_cli_vtu_and_png(tmp_path, lv, capsys):
    import meshio

    from lvuq.fibers.ldrb import DEFAULT_ANGLES as MODEL_A_FIBER_ANGLES
    from lvuq.fibers.ldrb import ldrb
    from lvuq.fibers.perturbation import rotate_frame

    path, vtu, png = tmp_path / "lv.msh", tmp_path / "s.vtu", tmp_path / "f.png"
    write_mesh(lv, path)
    argv = ["kl", str(path), "--sigma", "0.5", "--length", "5", "--vtu", str(vtu), "--png", str(png),
            "--png-lengths", "10", "5", "3", "--samples", "2", "--seed", "4"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["vtu"] == str(vtu) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = meshio.read(vtu).point_data
    angles = sample_fields(compute_kl(lv, 0.5, 5.0), 2, 4)
    base = ldrb(lv, **MODEL_A_FIBER_ANGLES)
    for i in range(2):
        np.testing.assert_allclose(data[f"angle_{i}"], angles[i], atol=1e-12)
        np.testing.assert_allclose(data[f"f_{i}"], rotate_frame(base, angles[i]).f, atol=1e-12)
    np.testing.assert_allclose(data["f"], base.f, atol=1e-12)


@pytest.mark.slow
@pytest.mark.benchmark
def test_benchmark_script_quick():
    """benchmarks/bench_kl.py --quick runs and agrees with compute_kl on the paper-size mesh."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_kl.py"), "--quick"],
                         capture_output=True, text=True, check=True)
    cases = json.loads(out.stdout)["cases"]
    assert [c["length"] for c in cases] == [3.0, 5.0, 10.0]
    n_kl = [c["n_kl"] for c in cases]
    assert n_kl[0] > n_kl[1] > n_kl[2]
