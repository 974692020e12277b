r"""Thick-walled sphere inflation against the semi-analytic incompressible solution.

Derivation (isotropic Guccione law bff = bxx = bfx = b, incompressible limit).
A sphere A <= R <= B inflated by an inner pressure p, outer surface free.
Incompressibility and radial symmetry give r(R)^3 = R^3 + a^3 - A^3 (a the
deformed inner radius), principal stretches lambda_theta = lambda_phi = r / R
and lambda_r = dr/dR = lambda_theta^-2. With E_i = (lambda_i^2 - 1) / 2 and
W = b (E_r^2 + 2 E_theta^2), Psi = C/2 (exp(W) - 1) and the principal Cauchy
stresses sigma_i = lambda_i dPsi/dlambda_i - q (q the Lagrange multiplier):

    sigma_theta - sigma_r = C b exp(W) (E_theta lambda_theta^2 - E_r lambda_r^2).

Radial equilibrium d sigma_r / dr + 2 (sigma_r - sigma_theta) / r = 0 with
sigma_r(a) = -p and sigma_r(b) = 0 (b^3 = B^3 + a^3 - A^3) gives

    p = int_a^b 2 (sigma_theta - sigma_r) / r dr,

evaluated by adaptive quadrature; a follows by root finding. (The factor 2
is the two hoop directions of the sphere.)

The FE model is nearly incompressible, Psi_vol = K (J ln J - J + 1). With
C = 1 kPa, b = 5 the small-strain shear modulus is mu = C b / 2 = 2.5 kPa; we
take K = 250 kPa (K / mu = 100, Poisson ratio about 0.495): the compressible
solution is then within ~0.1% of the incompressible one, while P1 tetrahedra
still converge visibly (at K / mu = 1000 P1 locks: the error drops only from
22% to 12% over the same meshes). Errors are relative errors of the radial
displacement a - A of the inner surface (mean over its vertices).
"""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from lvuq.fem.generate import sphere_octant
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, solve

A, B = 1.0, 1.5
C, BETA, K = 1.0, 5.0, 250.0
P = 1.0  # kPa: the inner radius grows by about 17%


def pressure_for_inner_radius(a: float) -> float:
    outer = (B**3 + a**3 - A**3) ** (1.0 / 3.0)

    def integrand(r):
        R = (r**3 - a**3 + A**3) ** (1.0 / 3.0)
        lt = r / R
        lr = lt**-2
        Et, Er = 0.5 * (lt**2 - 1.0), 0.5 * (lr**2 - 1.0)
        W = BETA * (Er**2 + 2.0 * Et**2)
        return 2.0 * C * BETA * np.exp(W) * (Et * lt**2 - Er * lr**2) / r

    return quad(integrand, a, outer, epsabs=1e-13, epsrel=1e-12)[0]


A_EXACT = brentq(lambda a: pressure_for_inner_radius(a) - P, A, 2.0 * A, xtol=1e-14)
B_EXACT = (B**3 + A_EXACT**3 - A**3) ** (1.0 / 3.0)


def fe_radii(element: str, n_angle: int, n_radial: int) -> tuple[float, float]:
    mesh = sphere_octant(n_angle, n_radial, A, B)
    bcs = [Dirichlet("X0", (0,)), Dirichlet("Y0", (1,)), Dirichlet("Z0", (2,)), Pressure("INNER", P)]
    pb = MechanicsProblem(mesh, Guccione(C, K, BETA, BETA, BETA), ([1, 0, 0], [0, 1, 0], [0, 0, 1]), element, bcs)
    sol = solve(pb, load_steps=4)
    assert sol.converged, sol.reason
    x = mesh.points + pb.vertex_displacement(sol.u)
    inner = np.linalg.norm(x[np.unique(mesh.facet_group("INNER"))], axis=1).mean()
    outer = np.linalg.norm(x[np.unique(mesh.facet_group("OUTER"))], axis=1).mean()
    return inner, outer


def errors(element, n_angle, n_radial):
    a, b = fe_radii(element, n_angle, n_radial)
    return abs(a - A_EXACT) / (A_EXACT - A), abs(b - B_EXACT) / (B_EXACT - B)


def test_semi_analytic_solution_is_consistent():
    # zero pressure at the undeformed radius, increasing with inflation
    assert pressure_for_inner_radius(A) == pytest.approx(0.0, abs=1e-14)
    assert pressure_for_inner_radius(1.1) < P < pressure_for_inner_radius(1.3)
    assert 1.15 < A_EXACT < 1.2


def test_p2_quick_comparison():
    ea, eb = errors("P2", 8, 4)
    assert ea < 0.02 and eb < 0.03


def test_p1_error_decreases_first_order():
    e = [errors("P1", 4 * 2**k, 2 * 2**k)[0] for k in range(3)]
    assert e[2] < 0.06
    assert e[0] > e[1] > e[2]
    assert e[0] / e[1] > 1.6 and e[1] / e[2] > 1.6


@pytest.mark.slow
def test_p2_error_decreases_faster():
    e = [errors("P2", 4 * 2**k, 2 * 2**k)[0] for k in range(3)]
    assert e[0] > e[1] > e[2]
    assert e[0] / e[1] > 3.0 and e[1] / e[2] > 3.0
    assert e[2] < 0.004


@pytest.mark.slow
def test_p1_fine_mesh():
    """P1 at 32 x 16 (about 27,000 dofs): 1.5% error (20.7%, 11.4%, 5.1% on the coarser meshes)."""
    assert errors("P1", 32, 16)[0] < 0.02
