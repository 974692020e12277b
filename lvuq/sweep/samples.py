"""Deterministic, nested sample sequences of a study, one per role.

Every sample has a role - collocation (PCE fit), validation (model selection)
or qmc (direct QMC verification) - and a ``role_index``, its position in its
role's sequence. Each role draws from its own deterministic sequence of the
study's rule, in ``d`` = number of uncertain inputs dimensions:

- ``stream(role)`` is a scipy.stats.qmc Halton (rule ``"halton"``) or Sobol'
  (``"sobol"``) sequence, or for rule ``"random"`` a numpy Generator, seeded by
  ``numpy.random.SeedSequence(design.seed, spawn_key=(role_code,))``.
- Collocation (code 0) is scrambled with that seed when ``design.scramble``
  (default; unscrambled Halton's first points are strongly correlated between
  the high-prime dimensions, which makes small PCE fits ill-conditioned) and the
  plain sequence otherwise. Validation (1) and qmc (2) are always scrambled,
  each with its own seed, so they are different point sets from the
  collocation one and from each other. Disjoint index ranges of one sequence
  were rejected: Halton points at index ``offset + k`` with an offset like
  ``2^30`` are the points ``k`` shifted by ``2^-31`` in the base-2 dimension,
  and strided subsequences fill only a slab in the stride's base.
- The first point (index 0, the origin for unscrambled sequences, which the
  inverse CDF of a normal maps to -inf) is skipped: role_index k is point k + 1.
- Unit-cube points are mapped to input values by inverse CDFs
  (:func:`lvuq.uq.distributions.to_inputs`) in :mod:`lvuq.workflow.design`,
  which also counts the samples of each role.

Every sequence is nested: more samples extend a study (role_index n, n+1, ...)
and never move the existing ones. The collocation sequence has length
``max over (order, ratio) of ceil(ratio * M(order, d))`` and the PCE of order N
with ratio r uses the collocation samples with ``role_index < r M(N, d)``.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

__all__ = ["ROLES", "DesignRows", "unit_points"]

ROLES = ("collocation", "validation", "qmc")
_EPS = 2.0**-53


@dataclasses.dataclass(frozen=True)
class DesignRows:
    """A block of samples: inputs ``x (n, d)``, ``role (n,)`` int8 codes, ``role_index (n,)`` int64."""

    x: np.ndarray
    role: np.ndarray
    role_index: np.ndarray

    def __len__(self) -> int:
        return int(self.role.shape[0])


def unit_points(rule: str, d: int, role: int, start: int, stop: int, seed: int = 0,
                scramble: bool = True) -> np.ndarray:
    """Points ``start..stop-1`` of the stream of ``role`` (0, 1, 2), in (0, 1)^d, shape (n, d).

    >>> a = unit_points("halton", 2, 0, 0, 8)
    >>> b = unit_points("halton", 2, 0, 5, 8)
    >>> bool(np.array_equal(a[5:], b))
    True
    """
    from scipy.stats import qmc

    n = stop - start
    if n <= 0:
        return np.empty((0, d))
    ss = np.random.SeedSequence(seed, spawn_key=(role,))
    rng = np.random.default_rng(ss)
    if rule == "random":
        u = rng.random((stop + 1, d))[start + 1:]
    elif rule in ("halton", "sobol"):
        engine_cls = qmc.Halton if rule == "halton" else qmc.Sobol
        engine = engine_cls(d, scramble=bool(scramble or role != 0), rng=rng)
        engine.fast_forward(start + 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Sobol' balance warning for n != 2^m
            u = engine.random(n)
    else:
        raise ValueError(f"unknown design rule {rule!r}; allowed: halton, sobol, random")
    return np.clip(u, _EPS, 1.0 - _EPS)
