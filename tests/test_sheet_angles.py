r"""The sheet angles beta_endo, beta_epi cannot change anything: the Guccione law of SPEC 1.1 is
transversely isotropic about the fiber.

W = bff Eff^2 + bxx (Ess^2 + Enn^2 + Esn^2 + Ens^2) + bfx (Efn^2 + Enf^2 + Efs^2 + Esf^2). With P the
projector onto the plane orthogonal to f, the bxx term is |P E P|^2 and the bfx term is
2 (|E f|^2 - Eff^2): both depend on f and E only, not on how s and n are chosen in that plane. The LDRB
sheet angle beta rotates (s, n) about f (f does not depend on beta), so the energy, the stresses, the
tangent, every FE solution and every QoI are the same for all beta: the total Sobol indices of
beta_endo and beta_epi are exactly 0 (an orthotropic law, e.g. Holzapfel-Ogden with a sheet term,
would be needed for the sheet angles of the original study to matter).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import SOLVE_RTOL
from lvuq.lv.model import LVForwardMap, model_a_means
from lvuq.mechanics.guccione import Guccione, first_piola, strain_energy, tangent

ROOT = Path(__file__).resolve().parents[1]
COARSE = ROOT / "meshes" / "lv-coarse.msh"
MAT = Guccione(C=1.1, K=10.0, bff=6.6, bxx=4.0, bfx=2.6)


def _random_frames(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]  # columns f, s, n, orthonormal


def _rotate_about_fiber(frame, theta):
    f, s, n = frame[..., 0], frame[..., 1], frame[..., 2]
    c, si = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.stack([f, c * s + si * n, -si * s + c * n], axis=-1)


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(11)
    n = 200
    F = np.eye(3) + 0.3 * rng.normal(size=(n, 3, 3))
    F = F[np.linalg.det(F) > 0.2]
    frames = _random_frames(rng, len(F))
    theta = rng.uniform(-np.pi, np.pi, len(F))
    return F, frames, _rotate_about_fiber(frames, theta)


def test_energy_stress_and_tangent_do_not_change_under_rotations_about_the_fiber(states):
    F, frame, turned = states
    np.testing.assert_allclose(strain_energy(MAT, F, turned), strain_energy(MAT, F, frame), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(first_piola(MAT, F, turned), first_piola(MAT, F, frame), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(tangent(MAT, F, turned), tangent(MAT, F, frame), rtol=1e-9, atol=1e-9)
    # nor under a change of handedness (n -> -n)
    flipped = frame * np.array([1.0, 1.0, -1.0])
    np.testing.assert_allclose(strain_energy(MAT, F, flipped), strain_energy(MAT, F, frame), rtol=1e-11, atol=1e-12)


def test_the_check_can_fail_rotating_the_fiber_changes_the_energy(states):
    F, frame, _ = states
    # a rotation about s moves f: the energy changes (bff != bxx != bfx)
    about_s = np.stack([frame[..., 2], frame[..., 1], -frame[..., 0]], axis=-1)
    diff = np.abs(strain_energy(MAT, F, about_s) - strain_energy(MAT, F, frame))
    assert np.median(diff / strain_energy(MAT, F, frame)) > 1e-2


def test_the_plane_terms_are_the_invariants_of_f_and_E(states):
    """bxx and bfx terms as written in SPEC 1.1 equal |P E P|^2 and 2 (|E f|^2 - Eff^2)."""
    F, frame, _ = states
    E = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(3))
    El = np.swapaxes(frame, 1, 2) @ E @ frame  # El[a, b] = e_a . E e_b
    plane = El[:, 1, 1] ** 2 + El[:, 2, 2] ** 2 + El[:, 1, 2] ** 2 + El[:, 2, 1] ** 2
    shear = El[:, 0, 2] ** 2 + El[:, 2, 0] ** 2 + El[:, 0, 1] ** 2 + El[:, 1, 0] ** 2
    f = frame[..., 0]
    P = np.eye(3) - f[:, :, None] * f[:, None, :]
    Ef = np.einsum("kij,kj->ki", E, f)
    Eff = np.einsum("ki,ki->k", f, Ef)
    np.testing.assert_allclose(plane, np.sum((P @ E @ P) ** 2, axis=(1, 2)), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(shear, 2 * (np.sum(Ef**2, axis=1) - Eff**2), rtol=1e-11, atol=1e-14)


@pytest.fixture(scope="module")
def lv():
    return LVForwardMap(COARSE)


def test_lv_fibers_do_not_depend_on_beta_and_the_fe_residual_neither(lv):
    base = model_a_means()
    other = dict(base, beta_endo=-10.0, beta_epi=80.0)
    f0, f1 = lv.fibers(base), lv.fibers(other)
    np.testing.assert_allclose(f1.f, f0.f, atol=1e-14)
    assert np.max(np.abs(f1.s - f0.s)) > 0.5  # the sheets did turn
    p0, p1 = lv.problem(base), lv.problem(other)
    u = 0.05 * np.random.default_rng(3).normal(size=p0.n_dofs)
    assert p1.energy(u) == pytest.approx(p0.energy(u), rel=1e-12)
    r0, r1 = p0.residual(u), p1.residual(u)
    np.testing.assert_allclose(r1, r0, atol=1e-11 * np.max(np.abs(r0)))


def test_lv_qois_are_the_same_for_any_sheet_angles(lv):
    base = lv.solve(model_a_means())
    other = lv.solve(dict(model_a_means(), beta_endo=-10.0, beta_epi=80.0))
    assert base.converged and other.converged
    for k, v in base.qoi.items():
        assert other.qoi[k] == pytest.approx(v, rel=SOLVE_RTOL), k
