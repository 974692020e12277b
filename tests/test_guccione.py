"""Guccione material: validation, presets, and stress/tangent = derivatives of the energy."""

import numpy as np
import pytest

from lvuq.errors import InputError
from lvuq.mechanics.guccione import Guccione, first_piola, second_piola, strain_energy, tangent

MAT = Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)


def _random_state(seed, left_handed=False):
    rng = np.random.default_rng(seed)
    F = np.eye(3) + 0.15 * rng.standard_normal((3, 3))
    R, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if (np.linalg.det(R) > 0) == left_handed:
        R[:, 2] *= -1.0
    return F, R


@pytest.mark.parametrize("name", ["C", "K", "bff", "bxx", "bfx"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "x"])
def test_validation_names_field_and_value(name, bad):
    kwargs = dict(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)
    kwargs[name] = bad
    with pytest.raises(InputError) as info:
        Guccione(**kwargs)
    assert name in str(info.value) and repr(bad) in str(info.value)


def test_model_a_mean_is_spec_table():
    assert Guccione.model_a_mean() == Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)


def test_reference_state_is_stress_free():
    F, R = np.eye(3), _random_state(0)[1]
    assert strain_energy(MAT, F, R) == pytest.approx(0.0, abs=1e-14)
    assert np.abs(second_piola(MAT, F, R)).max() < 1e-14


@pytest.mark.parametrize("left", [False, True])
def test_S_is_derivative_of_energy_in_E(left):
    """S = dPsi/dE by central differences, with F = sqrt(I + 2E) (symmetric stretch)."""
    _, R = _random_state(1, left)
    rng = np.random.default_rng(2)
    E = 0.1 * rng.standard_normal((3, 3))
    E = 0.5 * (E + E.T)

    def psi(E):
        w, v = np.linalg.eigh(np.eye(3) + 2.0 * E)
        return strain_energy(MAT, (v * np.sqrt(w)) @ v.T, R)

    w, v = np.linalg.eigh(np.eye(3) + 2.0 * E)
    S = second_piola(MAT, (v * np.sqrt(w)) @ v.T, R)
    h = 1e-6
    S_fd = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            d = np.zeros((3, 3))
            d[i, j] += 0.5 * h
            d[j, i] += 0.5 * h
            S_fd[i, j] = (psi(E + d) - psi(E - d)) / (2 * h)
    assert np.allclose(S, S_fd, rtol=1e-7, atol=1e-8 * np.abs(S).max())


@pytest.mark.parametrize("seed,left", [(3, False), (4, True)])
def test_P_and_tangent_are_derivatives(seed, left):
    F, R = _random_state(seed, left)
    P, A = first_piola(MAT, F, R), tangent(MAT, F, R)
    h = 1e-6
    P_fd, A_fd = np.zeros((3, 3)), np.zeros((3, 3, 3, 3))
    for k in range(3):
        for L in range(3):
            d = np.zeros((3, 3))
            d[k, L] = h
            P_fd[k, L] = (strain_energy(MAT, F + d, R) - strain_energy(MAT, F - d, R)) / (2 * h)
            A_fd[:, :, k, L] = (first_piola(MAT, F + d, R) - first_piola(MAT, F - d, R)) / (2 * h)
    assert np.abs(P - P_fd).max() < 1e-7 * np.abs(P).max()
    assert np.abs(A - A_fd).max() < 1e-7 * np.abs(A).max()
    # P = F S and the major symmetry of the hyperelastic tangent
    assert np.allclose(P, F @ second_piola(MAT, F, R))
    assert np.allclose(A, A.transpose(2, 3, 0, 1))


def test_objectivity_and_isotropic_limit():
    F, R = _random_state(5)
    Q, _ = np.linalg.qr(np.random.default_rng(6).standard_normal((3, 3)))
    assert strain_energy(MAT, Q @ F, R) == pytest.approx(strain_energy(MAT, F, R), rel=1e-12)
    iso = Guccione(C=2.0, K=50.0, bff=5.0, bxx=5.0, bfx=5.0)
    _, R2 = _random_state(7)
    assert strain_energy(iso, F, R) == pytest.approx(strain_energy(iso, F, R2), rel=1e-12)


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(8)
    F = np.eye(3) + 0.1 * rng.standard_normal((4, 2, 3, 3))
    R = np.broadcast_to(_random_state(9)[1], (4, 2, 3, 3))
    A = tangent(MAT, F, R)
    assert A.shape == (4, 2, 3, 3, 3, 3)
    assert np.allclose(A[1, 1], tangent(MAT, F[1, 1], R[1, 1]))
