"""Deterministic, nested sample sequences of a study, one per role.

Every sample has a role - collocation (PCE fit), validation (model selection)
or qmc (direct QMC verification) - and a ``role_index``, its position in its
role's sequence. Each role draws from its own deterministic sequence of the
study's rule, in ``d`` = number of uncertain inputs dimensions:

- ``stream(role)`` is a scipy.stats.qmc Halton (rule ``"halton"``) or Sobol'
  (``"sobol"``) sequence, or for rule ``"random"`` a numpy Generator, seeded by
  ``numpy.random.SeedSequence(design.seed, spawn_key=(role_code,))``. The
  Halton points are computed here (:func:`halton`, equal to scipy's bit for
  bit, tested), so that a study's start does not import scipy.stats (0.9 s of CPU).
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
import math
import warnings

import numpy as np

__all__ = ["ROLES", "DesignRows", "halton", "unit_points"]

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
    n = stop - start
    if n <= 0:
        return np.empty((0, d))
    ss = np.random.SeedSequence(seed, spawn_key=(role,))
    rng = np.random.default_rng(ss)
    if rule == "random":
        u = rng.random((stop + 1, d))[start + 1:]
    elif rule == "halton":
        u = halton(d, start + 1, stop + 1, rng, scramble=bool(scramble or role != 0))
    elif rule == "sobol":
        from scipy.stats import qmc

        engine = qmc.Sobol(d, scramble=bool(scramble or role != 0), rng=rng)
        engine.fast_forward(start + 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Sobol' balance warning for n != 2^m
            u = engine.random(n)
    else:
        raise ValueError(f"unknown design rule {rule!r}; allowed: halton, sobol, random")
    return np.clip(u, _EPS, 1.0 - _EPS)


_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89, 97)


def _primes(d: int) -> list[int]:
    """The first ``d`` primes."""
    out = list(_PRIMES[:d])
    k = out[-1] + 2 if out else 2
    while len(out) < d:
        if all(k % p for p in out if p * p <= k):
            out.append(k)
        k += 1 if k == 2 else 2
    return out


def halton(d: int, start: int, stop: int, rng: np.random.Generator, scramble: bool = True) -> np.ndarray:
    """Points ``start..stop-1`` (shape (n, d), in [0, 1)) of the Halton sequence that
    ``scipy.stats.qmc.Halton(d, scramble=scramble, rng=rng)`` draws, bit for bit.

    Dimension j is the van der Corput sequence in the j-th prime base b; scrambled
    (Owen 2017, Algorithm 1), digit k of the index is mapped by the k-th of
    ``ceil(54 / log2 b) - 1`` random permutations of ``range(b)``, drawn by
    ``shuffle`` from a Generator spawned from ``rng``'s seed sequence, one
    dimension after the other, as scipy does.

    >>> halton(2, 0, 4, np.random.default_rng(0), scramble=False).tolist()
    [[0.0, 0.0], [0.5, 0.3333333333333333], [0.25, 0.6666666666666666], [0.75, 0.1111111111111111]]
    """
    bases = _primes(d)
    perms: list = [None] * d
    if scramble:  # scipy's QMCEngine spawns a Generator of its own from the one it is given
        bg = rng.bit_generator
        own = np.random.Generator(type(bg)(bg.seed_seq.spawn(1)[0]))
        for j, b in enumerate(bases):
            perms[j] = np.repeat(np.arange(b)[None], math.ceil(54 / math.log2(b)) - 1, axis=0)
            for perm in perms[j]:
                own.shuffle(perm)
    index = np.arange(start, stop, dtype=np.int64)
    out = np.zeros((index.size, d))
    for j, b in enumerate(bases):
        q, col, b2r = index.copy(), out[:, j], 1.0 / b
        if scramble:
            for perm in perms[j]:
                col += perm[q % b] * b2r
                q //= b
                b2r /= b
        else:
            while q.any():
                col += (q % b) * b2r
                q //= b
                b2r /= b
    return out
