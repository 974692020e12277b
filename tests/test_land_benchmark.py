"""Land et al. (2015), "Verification of cardiac mechanics software", problem 1.

A 10 x 1 x 1 beam clamped at x = 0, transversely isotropic Guccione law
(C = 2 kPa, bf = 8, bt = 2, bfs = 4; fibers along x), a follower pressure of
0.004 kPa on the bottom face. The participating codes (incompressible or
nearly so) agree on a deflection of the point (10, 0.5, 1) of about 4.15-4.2
in z. We use K = 100 kPa (K / C = 50); P1 tetrahedra lock, P2 do not.
"""

from __future__ import annotations

import numpy as np
import pytest

from lvuq.fem.generate import box
from lvuq.mechanics.guccione import Guccione
from lvuq.mechanics import solve
from lvuq.mechanics.problem import Dirichlet, MechanicsProblem, Pressure

AXES = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))


def tip_deflection(n: tuple[int, int, int], element: str) -> float:
    mesh = box(*n, lengths=(10.0, 1.0, 1.0))
    problem = MechanicsProblem(mesh, Guccione.land_beam(), AXES, element,
                               [Dirichlet("LEFT"), Pressure("BOTTOM", 0.004)])
    sol = solve(problem, load_steps=5)
    assert sol.converged, sol.reason
    return float(problem.deformed_points(sol.u, [[10.0, 0.5, 1.0]])[0, 2])


def test_land_beam_p2_matches_published_deflection():
    assert Guccione.land_beam() == Guccione(C=2.0, K=100.0, bff=8.0, bxx=2.0, bfx=4.0)
    z = tip_deflection((20, 2, 2), "P2")
    assert 4.05 < z < 4.25


@pytest.mark.slow
def test_land_beam_converges_to_published_deflection():
    coarse = tip_deflection((20, 2, 2), "P2")
    fine = tip_deflection((40, 4, 4), "P2")
    assert 4.12 < fine < 4.22
    assert abs(fine - 4.17) < abs(coarse - 4.17)
    # P1 locks but approaches from below under refinement
    p1 = [tip_deflection(n, "P1") for n in ((20, 2, 2), (40, 4, 4))]
    assert p1[0] < p1[1] < fine
