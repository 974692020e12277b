"""Homogeneous deformations are reproduced exactly, with the closed-form Guccione stress.

The closed form is written out here independently of lvuq.mechanics.guccione:
for a constant F and the frame R = [f s n],

    E = (F^T F - I) / 2,   E_ab = R_a . E R_b,
    W = bff E_ff^2 + bxx (E_ss^2 + E_nn^2 + 2 E_sn^2) + bfx (2 E_fs^2 + 2 E_fn^2),
    S = C exp(W) sum_ab B_ab E_ab R_a (x) R_b + K J ln J C^-1,
    sigma = F S F^T / J.
"""

import numpy as np
import pytest

from lvuq.errors import InputError
from lvuq.fem.generate import box
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, solve

MAT = Guccione(C=2.0, K=20.0, bff=8.0, bxx=2.0, bfx=4.0)
FACES = ("LEFT", "RIGHT", "FRONT", "BACK", "BOTTOM", "TOP")


def closed_form_cauchy(mat, F, R):
    C_ = F.T @ F
    E = 0.5 * (C_ - np.eye(3))
    El = R.T @ E @ R
    B = np.array([[mat.bff, mat.bfx, mat.bfx], [mat.bfx, mat.bxx, mat.bxx], [mat.bfx, mat.bxx, mat.bxx]])
    W = sum(B[a, b] * El[a, b] ** 2 for a in range(3) for b in range(3))
    S = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            S += mat.C * np.exp(W) * B[a, b] * El[a, b] * np.outer(R[:, a], R[:, b])
    J = np.linalg.det(F)
    S += mat.K * J * np.log(J) * np.linalg.inv(C_)
    return F @ S @ F.T / J


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


STATES = {
    "uniaxial": np.diag([1.15, 0.95, 0.96]),
    "biaxial": np.diag([1.1, 1.08, 0.86]),
    "shear": np.eye(3) + 0.2 * np.outer([1, 0, 0], [0, 1, 0]),
}


@pytest.mark.parametrize("element", ["P1", "P2"])
@pytest.mark.parametrize("state", sorted(STATES))
def test_imposed_homogeneous_deformation(element, state):
    F = STATES[state]
    R = _rotation([1.0, 2.0, 0.5], 0.7)
    mesh = box(2, 2, 2, lengths=(1.0, 1.0, 1.2), distort=0.2, rng=3)
    disp = lambda X: X @ (F - np.eye(3)).T  # noqa: E731
    bcs = [Dirichlet(face, (0, 1, 2), disp) for face in FACES]
    pb = MechanicsProblem(mesh, MAT, (R[:, 0], R[:, 1], R[:, 2]), element, bcs)
    sol = solve(pb, load_steps=2, rtol=1e-12)
    assert sol.converged, sol.reason
    exact = disp(pb.space.node_points).ravel()
    assert np.abs(sol.u - exact).max() < 1e-9
    sigma = pb.cauchy_stress(sol.u)
    expected = closed_form_cauchy(MAT, F, R)
    assert np.abs(sigma - expected).max() < 1e-8 * np.abs(expected).max()
    assert np.allclose(pb.cell_J(sol.u), np.linalg.det(F))
    f_cur = F @ R[:, 0] / np.linalg.norm(F @ R[:, 0])
    assert np.allclose(pb.fiber_stress(sol.u), f_cur @ expected @ f_cur)
    # probes at arbitrary reference points (and at a corner) move with F
    X = np.vstack([np.random.default_rng(4).uniform(0.0, 1.0, (20, 3)) * [1.0, 1.0, 1.2], [1.0, 1.0, 1.2]])
    assert np.allclose(pb.deformed_points(sol.u, X), X @ F.T, atol=1e-9)
    with pytest.raises(InputError):
        pb.probe(sol.u, [[2.0, 0.5, 0.5]])


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_uniaxial_traction_by_negative_follower_pressure(element):
    """Rollers on x=0, y=0, z=0; pressure -T on x=Lx pulls with T on the current face."""
    T = 3.0
    mesh = box(2, 2, 2, lengths=(1.0, 0.8, 0.6))
    bcs = [Dirichlet("LEFT", (0,)), Dirichlet("FRONT", (1,)), Dirichlet("BOTTOM", (2,)), Pressure("RIGHT", -T)]
    pb = MechanicsProblem(mesh, MAT, ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]), element, bcs)
    sol = solve(pb, load_steps=4, rtol=1e-12)
    assert sol.converged, sol.reason
    sigma = pb.cauchy_stress(sol.u)
    assert np.allclose(sigma[:, 0, 0], T, atol=1e-8)
    off = sigma.copy()
    off[:, 0, 0] = 0.0
    assert np.abs(off).max() < 1e-8
    # the deformation is homogeneous: u = (F - I) X with F diagonal
    F = pb.deformation_gradient(sol.u)
    assert np.abs(F - F[0, 0]).max() < 1e-9
    assert F[0, 0, 0, 0] > 1.0 and F[0, 0, 1, 1] < 1.0
    # and the closed form gives the same stress for that F
    assert np.allclose(closed_form_cauchy(MAT, F[0, 0], np.eye(3)), np.diag([T, 0.0, 0.0]), atol=1e-8)
