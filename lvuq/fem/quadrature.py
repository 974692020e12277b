"""Quadrature rules on the reference tetrahedron and triangle.

Reference tetrahedron: vertices (0,0,0), (1,0,0), (0,1,0), (0,0,1), volume 1/6.
Reference triangle: vertices (0,0), (1,0), (0,1), area 1/2.
Weights sum to the reference measure; all weights are positive.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from lvuq.errors import InputError

__all__ = ["QuadratureRule", "tet_rule", "triangle_rule"]


@dataclass(frozen=True, eq=False)
class QuadratureRule:
    """Points (n, dim) in reference coordinates and weights (n,)."""

    points: np.ndarray
    weights: np.ndarray
    degree: int

    @property
    def n_points(self) -> int:
        return int(self.weights.shape[0])


def _orbit(bary: tuple[float, ...]) -> np.ndarray:
    """Distinct permutations of barycentric coordinates."""
    return np.array(sorted(set(permutations(bary))), dtype=float)


def _tet(degree: int) -> QuadratureRule:
    if degree <= 1:
        return QuadratureRule(np.full((1, 3), 0.25), np.array([1.0 / 6.0]), 1)
    if degree == 2:
        a, b = 0.5854101966249685, 0.1381966011250105
        bary = _orbit((a, b, b, b))
        return QuadratureRule(bary[:, 1:], np.full(4, 1.0 / 24.0), 2)
    if degree <= 5:
        # 14-point degree-5 rule with positive weights (Walkington 2000 /
        # Jaskowiec & Sukumar 2020), weights already scaled to volume 1/6.
        blocks = []
        weights = []
        for a, w in ((0.0927352503108912, 0.01224884051939366), (0.3108859192633006, 0.01878132095300264)):
            orb = _orbit((a, a, a, 1.0 - 3.0 * a))
            blocks.append(orb)
            weights.append(np.full(len(orb), w))
        b = 0.4544962958743504
        orb = _orbit((b, b, 0.5 - b, 0.5 - b))
        blocks.append(orb)
        weights.append(np.full(len(orb), 0.007091003462846911))
        bary = np.vstack(blocks)
        return QuadratureRule(bary[:, 1:], np.concatenate(weights), 5)
    raise InputError(f"tetrahedron quadrature degree {degree} not available; allowed: 1..5")


def _tri(degree: int) -> QuadratureRule:
    if degree <= 1:
        return QuadratureRule(np.full((1, 2), 1.0 / 3.0), np.array([0.5]), 1)
    if degree == 2:
        bary = _orbit((2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0))
        return QuadratureRule(bary[:, 1:], np.full(3, 1.0 / 6.0), 2)
    if degree <= 4:
        # Dunavant degree-4, 6 points.
        blocks, weights = [], []
        for a, w in ((0.445948490915965, 0.223381589678011), (0.091576213509771, 0.109951743655322)):
            orb = _orbit((1.0 - 2.0 * a, a, a))
            blocks.append(orb)
            weights.append(np.full(len(orb), 0.5 * w))
        bary = np.vstack(blocks)
        return QuadratureRule(bary[:, 1:], np.concatenate(weights), 4)
    raise InputError(f"triangle quadrature degree {degree} not available; allowed: 1..4")


def tet_rule(degree: int) -> QuadratureRule:
    """A rule on the reference tetrahedron exact for polynomials of ``degree``.

    >>> r = tet_rule(5)
    >>> x = r.points
    >>> round(float(r.weights @ (x[:, 0] ** 2 * x[:, 1] ** 3)), 12) == round(2 * 6 / 40320, 12)
    True
    """
    return _tet(int(degree))


def triangle_rule(degree: int) -> QuadratureRule:
    """A rule on the reference triangle exact for polynomials of ``degree``.

    >>> r = triangle_rule(4)
    >>> round(float(r.weights @ (r.points[:, 0] ** 2 * r.points[:, 1] ** 2)), 10) == round(4 / 720, 10)
    True
    """
    return _tri(int(degree))
