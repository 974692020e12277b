"""The assembled Jacobian is the derivative of the residual; the residual is
the derivative of the energy (conservative part: material + Robin).

Distorted box, random (non-orthonormal, renormalised) P1 fiber fields,
follower pressures of both signs and a Robin spring; P1 and P2.
"""

import numpy as np
import pytest

from lvuq.fem.generate import box
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, Robin

MAT = Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)


def _fibers(mesh, rng):
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return tuple(Q[:, i] + 0.3 * rng.standard_normal((mesh.n_vertices, 3)) for i in range(3))


def _problem(element, bcs, seed=0):
    rng = np.random.default_rng(seed)
    mesh = box(2, 2, 2, lengths=(1.0, 1.2, 0.9), distort=0.25, rng=seed)
    return MechanicsProblem(mesh, MAT, _fibers(mesh, rng), element, bcs), rng


BCS = [Dirichlet("LEFT", (0, 1, 2)), Pressure("TOP", 1.3), Pressure("FRONT", -0.7), Robin("RIGHT", 2.0)]


@pytest.mark.parametrize("element,amplitude", [("P1", 0.04), ("P2", 0.01)])
def test_jacobian_is_derivative_of_residual(element, amplitude):
    pb, rng = _problem(element, BCS)
    u = amplitude * rng.standard_normal(pb.n_dofs)
    lam = 0.8
    K = pb.jacobian(u, lam).toarray()
    h = 1e-6
    K_fd = np.empty_like(K)
    for j in range(pb.n_dofs):
        e = np.zeros(pb.n_dofs)
        e[j] = h
        K_fd[:, j] = (pb.residual(u + e, lam) - pb.residual(u - e, lam)) / (2 * h)
    assert np.abs(K - K_fd).max() < 1e-7 * np.abs(K).max()
    # the follower pressure makes the tangent nonsymmetric: the test sees that term
    assert np.abs(K - K.T).max() > 1e-6 * np.abs(K).max()
    # the free block is the same matrix restricted
    Kf = pb.jacobian(u, lam, pb.free).toarray()
    assert np.array_equal(Kf, K[np.ix_(pb.free, pb.free)])


@pytest.mark.parametrize("element,amplitude", [("P1", 0.04), ("P2", 0.01)])
def test_residual_is_derivative_of_energy(element, amplitude):
    pb, rng = _problem(element, [Robin("RIGHT", 2.0), Robin("BOTTOM", 0.5)], seed=1)
    u = amplitude * rng.standard_normal(pb.n_dofs)
    r = pb.residual(u, 1.0)
    h = 1e-6
    r_fd = np.empty_like(r)
    for j in range(pb.n_dofs):
        e = np.zeros(pb.n_dofs)
        e[j] = h
        r_fd[j] = (pb.energy(u + e) - pb.energy(u - e)) / (2 * h)
    assert np.abs(r - r_fd).max() < 1e-7 * np.abs(r).max()


def test_pressure_load_at_reference_is_p_times_area_normal():
    """At u = 0 the pressure residual of a flat face is p * area * N, summed over its nodes."""
    pb, _ = _problem("P2", [Pressure("TOP", 1.5)])
    r = pb.residual(np.zeros(pb.n_dofs), 1.0).reshape(-1, 3).sum(axis=0)
    assert np.allclose(r, [0.0, 0.0, 1.5 * 1.0 * 1.2], atol=1e-12)
