"""Compiled (numba) element kernels agree with the numpy reference to round-off.

Residual (with its absolute-value magnitude), full tangent and free block;
P1 and P2; volume term (random non-orthonormal fibers of both handedness,
finite strain) and facet terms (follower pressures of both signs, a dead
load, a Robin spring).
"""

import numpy as np
import pytest

from lvuq.fem.generate import box
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, Robin
from lvuq.mechanics import kernels

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba not installed")

MAT = Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)
BCS = {
    "volume": [Dirichlet("LEFT")],
    "facets": [Dirichlet("LEFT", (0, 2)), Pressure("TOP", 1.3), Pressure("FRONT", -0.7),
               Pressure("BACK", 0.4, follower=False), Robin("RIGHT", 2.0)],
}


def _pair(element, bcs, seed):
    rng = np.random.default_rng(seed)
    mesh = box(2, 3, 2, lengths=(1.0, 1.2, 0.9), distort=0.25, rng=seed)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    fibers = tuple(Q[:, i] + 0.3 * rng.standard_normal((mesh.n_vertices, 3)) for i in range(3))
    ref = MechanicsProblem(mesh, MAT, fibers, element, bcs, kernels="numpy")
    fast = MechanicsProblem(mesh, MAT, fibers, element, bcs, space=ref.space, kernels="numba")
    return ref, fast, rng


def _rel(a, b):
    return np.abs(a - b).max() / np.abs(a).max()


@pytest.mark.parametrize("terms", ["volume", "facets"])
@pytest.mark.parametrize("element", ["P1", "P2"])
def test_compiled_kernels_match_reference(element, terms):
    ref, fast, rng = _pair(element, BCS[terms], seed=3)
    assert ref.kernels == "numpy" and fast.kernels == "numba"
    u = (0.06 if element == "P1" else 0.015) * rng.standard_normal(ref.n_dofs)  # strains of ~10-30%
    assert np.all(np.linalg.det(ref.deformation_gradient(u)) > 0.2)
    lam = 0.8
    r_ref, m_ref = ref.residual(u, lam, magnitude=True)
    r_fast, m_fast = fast.residual(u, lam, magnitude=True)
    assert _rel(r_ref, r_fast) < 1e-12
    assert _rel(m_ref, m_fast) < 1e-12
    assert np.array_equal(fast.residual(u, lam), r_fast)
    K_ref = ref.jacobian(u, lam)
    K_fast = fast.jacobian(u, lam)
    assert _rel(K_ref.toarray(), K_fast.toarray()) < 1e-12
    Kf_ref = ref.jacobian(u, lam, ref.free)
    Kf_fast = fast.jacobian(u, lam, fast.free)
    assert np.array_equal(Kf_ref.indptr, Kf_fast.indptr) and np.array_equal(Kf_ref.indices, Kf_fast.indices)
    assert _rel(Kf_ref.data, Kf_fast.data) < 1e-12
    assert np.array_equal(Kf_fast.toarray(), K_fast.toarray()[np.ix_(fast.free, fast.free)])


def test_facet_terms_alone_match():
    """Only the facet terms: the difference of two problems with and without pressures."""
    ref, fast, rng = _pair("P2", [Dirichlet("LEFT"), Pressure("TOP", 2.0), Pressure("BOTTOM", 1.0, follower=False)], 5)
    ref0, fast0, _ = _pair("P2", [Dirichlet("LEFT")], 5)
    u = 0.015 * rng.standard_normal(ref.n_dofs)
    dr_ref = ref.residual(u) - ref0.residual(u)
    dr_fast = fast.residual(u) - fast0.residual(u)
    assert np.abs(dr_ref).max() > 0.1
    assert np.abs(dr_ref - dr_fast).max() < 1e-12 * np.abs(ref.residual(u)).max()
    dK_ref = (ref.jacobian(u) - ref0.jacobian(u)).toarray()
    dK_fast = (fast.jacobian(u) - fast0.jacobian(u)).toarray()
    assert np.abs(dK_ref).max() > 1e-3
    assert np.abs(dK_ref - dK_fast).max() < 1e-12 * np.abs(ref.jacobian(u).toarray()).max()


def test_kernel_choice_is_checked(monkeypatch):
    ref, _, _ = _pair("P1", BCS["volume"], 0)
    with pytest.raises(ValueError, match="kernels 'fortran' not known"):
        MechanicsProblem(ref.mesh, MAT, ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]), "P1", kernels="fortran")
    monkeypatch.setenv("LVUQ_KERNELS", "numpy")
    assert MechanicsProblem(ref.mesh, MAT, ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]), "P1").kernels == "numpy"


def test_cache_dir_falls_back_when_package_is_read_only(tmp_path, monkeypatch):
    """A read-only install caches compiled kernels in the user cache folder."""
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(kernels, "_writable", lambda folder: str(folder).startswith(str(tmp_path)))
    assert kernels._cache_dir() == str(tmp_path / "lvuq" / "numba")
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere")
    assert kernels._cache_dir() == "/somewhere"


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_blocked_pattern_equals_general_construction(element):
    from lvuq.fem.assembly import Pattern, Space

    space = Space(box(3, 2, 2, distort=0.2, rng=0), element)
    fast = Pattern(space.cell_dofs, space.n_dofs)
    general = Pattern.__new__(Pattern)
    general._build_general(space.cell_dofs, space.n_dofs)
    for name in ("keys", "map", "indices", "indptr"):
        assert np.array_equal(getattr(fast, name), getattr(general, name)), name


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_the_compiled_fiber_frames_match_the_reference(element):
    """Random non-orthonormal vertex fields, left-handed at half the vertices: frames, signs, gradients in them."""
    rng = np.random.default_rng(5)
    mesh = box(2, 3, 2, lengths=(1.0, 1.2, 0.9), distort=0.25, rng=5)
    f, s, n = (np.eye(3)[i] + 0.3 * rng.standard_normal((mesh.n_vertices, 3)) for i in range(3))
    n[::2] *= -1.0
    ref = MechanicsProblem(mesh, MAT, (f, s, n), element, BCS["volume"], kernels="numpy")
    fast = MechanicsProblem(mesh, MAT, (f, s, n), element, BCS["volume"], space=ref.space, kernels="numba")
    assert {1.0, -1.0} <= set(np.unique(ref.frame_det).tolist())  # both handedness among the points
    assert np.array_equal(ref.frame_det, fast.frame_det)
    assert _rel(ref.frame, fast.frame) < 1e-12  # Gram-Schmidt of nearly parallel fields amplifies round-off
    assert _rel(ref.local_grads, fast.local_grads) < 1e-12
    R = fast.frame
    assert np.abs(np.einsum("cqij,cqik->cqjk", R, R) - np.eye(3)).max() < 1e-12  # orthonormal columns
