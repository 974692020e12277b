"""Warm starts of a worker's LV solves: the nearest earlier solution, not just the last one.

Samples of a sweep reach a worker in no particular order (collocation and
QMC points are spread over the whole input space), so the previous sample is
rarely the closest. :class:`WarmStarts` keeps the last ``size`` converged
solutions of one forward map with the sample coordinates they solved and
gives the one nearest to a new sample, the coordinates scaled by their range
among the kept samples (so inputs in degrees, kPa or standard-normal KL
coefficients weigh alike). Measured on lv-medium P1 with the Model A
collocation points of one worker (every other one of the first 160 of
the paper's Model A, 80 solves in sequence): 5.5 Newton updates per sample from the last solution, 4.7 from
the nearest, 19% less CPU time. Only the start of Newton changes: results
agree with cold solves to the Newton tolerance, as before.

Better than the nearest solution itself is a first-order prediction
(:meth:`WarmStarts.guesses`): with the derivatives ``S = du/dz`` of the
nominal solution ``u0`` at ``z0`` (:meth:`lvuq.lv.model.LVForwardMap.sensitivities`,
computed by the warm-up), the candidates ``u0 + S (z - z0)`` and
``u_near + S (z - z_near)``; Newton starts from the one with the smaller
residual (:func:`lvuq.lv.model.best_start`). Measured on the same kind of
sequence (lv-medium P1, 30 of 60 Model A collocation points): 4.8 Newton
updates per sample from the nearest solution, 3.6 from the better of the
two predictions; with the samples in a nearest-neighbour order
(:func:`lvuq.sweep.runner.near_first`) also 30% fewer GMRES iterations.

The first warm start of a worker, the nominal solution of its warm-up, is
kept on disk (:func:`stored_solution`, :func:`store_solution`; cache
``solutions`` of :func:`lvuq.cachedir.cache_dir`, keyed by the mesh's content,
the model options, the parameters and lvuq's source): the warm-up of the next
worker on that machine then solves from it (one Newton update, which also
loads the compiled kernels and factors the tangent) instead of from zero
with load stepping - lv-medium P1: 1.26 -> 0.07 s of CPU after the one-time
costs; P2: the P1 start and the P2 load steps saved.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["WarmStarts", "store_solution", "stored_solution"]


class WarmStarts:
    """The last ``size`` solutions of one forward map and their sample coordinates.

    Examples
    --------
    >>> w = WarmStarts(size=2)
    >>> w.nearest([0.0]) is None
    True
    >>> w.add([0.0, 10.0], np.zeros(3)); w.add([1.0, 30.0], np.ones(3))
    >>> float(w.nearest([0.9, 28.0])[0]), float(w.nearest([0.2, 11.0])[0])
    (1.0, 0.0)
    >>> float(w.nearest([0.5])[0])  # coordinates of another study on the same map: the last solution
    1.0
    """

    def __init__(self, size: int = 32):
        self.size = int(size)
        self._z: list[np.ndarray] = []
        self._u: list[np.ndarray] = []
        self.fallback: np.ndarray | None = None  # e.g. the warm-up's nominal solution
        self.origins: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def set_origin(self, names: Sequence[str], z0: Sequence[float], u0: np.ndarray, S: np.ndarray) -> None:
        """The solution ``u0`` at coordinates ``z0`` of the inputs ``names`` and its derivatives ``S``
        (n_dofs, len(names)) with respect to them, the base of :meth:`guesses` for samples of those inputs."""
        self.origins[tuple(names)] = (np.asarray(z0, dtype=float).ravel(), np.asarray(u0), np.asarray(S))

    def guesses(self, z: Sequence[float], names: Sequence[str] = ()) -> list[np.ndarray]:
        """Candidate starts for a sample at ``z`` (coordinates of the inputs ``names``).

        With an origin for these inputs: its first-order prediction ``u0 + S (z - z0)`` and, when a
        solution is kept, ``u_near + S (z - z_near)`` from the nearest one; else the nearest solution
        (:meth:`nearest`). Empty when there is nothing to start from.

        >>> w = WarmStarts()
        >>> w.set_origin(["a"], [0.0], np.zeros(2), np.array([[1.0], [2.0]]))
        >>> [g.tolist() for g in w.guesses([0.5], ["a"])]
        [[0.5, 1.0]]
        >>> w.add([1.0], np.array([1.5, 2.0]))
        >>> [g.tolist() for g in w.guesses([0.5], ["a"])]
        [[0.5, 1.0], [1.0, 1.0]]
        """
        origin = self.origins.get(tuple(names))
        z = np.asarray(z, dtype=float).ravel()
        if origin is None or origin[0].size != z.size:
            u = self.nearest(z)
            return [] if u is None else [u]
        z0, u0, S = origin
        out = [u0 + S @ (z - z0)]
        k = self._nearest_index(z)
        if k is not None:
            out.append(self._u[k] + S @ (z - self._z[k]))
        return out

    def __len__(self) -> int:
        return len(self._u)

    def add(self, z: Sequence[float], u: np.ndarray) -> None:
        """Keep the solution ``u`` of the sample at coordinates ``z`` (the oldest goes beyond ``size``)."""
        self._z.append(np.asarray(z, dtype=float).ravel())
        self._u.append(u)
        if len(self._u) > self.size:
            del self._z[0], self._u[0]

    def nearest(self, z: Sequence[float]) -> np.ndarray | None:
        """The kept solution nearest to ``z`` (range-scaled distance); the fallback when none is kept."""
        if not self._u:
            return self.fallback
        k = self._nearest_index(z)
        return self._u[-1] if k is None else self._u[k]  # None: only samples of another study on the map

    def _nearest_index(self, z: Sequence[float]) -> int | None:
        """Index of the kept solution nearest to ``z`` among those of its length (None: none)."""
        z = np.asarray(z, dtype=float).ravel()
        same = [i for i, zi in enumerate(self._z) if zi.size == z.size]  # another study may share the map
        if not same:
            return None
        Z = np.vstack([self._z[i] for i in same])
        span = Z.max(axis=0) - Z.min(axis=0)
        span[span <= 0.0] = 1.0
        return same[int(np.argmin((((Z - z) / span) ** 2).sum(axis=1)))]


def stored_solution(key: str | None, shape: int | tuple[int, ...]) -> np.ndarray | None:
    """The array kept under ``key`` (cache ``solutions``) if it has this shape and finite values, else None."""
    from lvuq.cachedir import load_array

    u = load_array("solutions", key)
    shape = (int(shape),) if np.isscalar(shape) else tuple(int(n) for n in shape)
    ok = u is not None and u.shape == shape and u.dtype == np.float64 and np.all(np.isfinite(u))
    return u if ok else None


def store_solution(key: str | None, u: np.ndarray) -> None:
    """Keep the array ``u`` (a solution, its derivatives) under ``key`` (atomic; a failure to write is ignored)."""
    from lvuq.cachedir import save_array

    save_array("solutions", key, np.asarray(u, dtype=np.float64))
