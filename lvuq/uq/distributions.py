"""Input distributions of a study and their chaospy counterparts.

An input is described by a plain mapping, as stored in the study group's
attributes (``attrs["inputs"]``)::

    {"name": "C", "distribution": "lognormal", "mean": 1.1, "std": 0.165}
    {"name": "bff", "distribution": "normal", "mean": 6.6, "std": 0.99}
    {"name": "x1", "distribution": "uniform", "lower": -3.14, "upper": 3.14}

The mean and std of a log-normal input are those of the variable itself;
the parameters of its logarithm follow from
``s^2 = ln(1 + (std/mean)^2)``, ``m = ln(mean) - s^2 / 2``.

Standard coordinates (:func:`standard_coordinates`, :func:`from_standard`):
the Gaussian coordinate ``(x - mean) / std`` of a normal input and
``(ln x - m) / s`` of a log-normal one (standard normal under the input's
distribution), the uniform coordinate ``(x - lower) / (upper - lower)`` in
[0, 1] of a uniform one. Emulators and the calibration work in them.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

__all__ = ["DISTRIBUTIONS", "from_standard", "lognormal_parameters", "make_distribution", "make_joint",
           "standard_coordinates", "to_inputs", "widen"]

DISTRIBUTIONS = ("normal", "lognormal", "uniform")


def lognormal_parameters(mean: float, std: float) -> tuple[float, float]:
    """(mu, sigma) of ln X for a log-normal X with the given mean and std.

    >>> mu, s = lognormal_parameters(10.0, 1.5)
    >>> round(math.exp(mu + s**2 / 2), 12)
    10.0
    """
    s2 = math.log1p((std / mean) ** 2)
    return math.log(mean) - 0.5 * s2, math.sqrt(s2)


def make_distribution(spec: Mapping):
    """The chaospy distribution of one input mapping."""
    import chaospy

    kind = spec["distribution"]
    if kind == "normal":
        return chaospy.Normal(float(spec["mean"]), float(spec["std"]))
    if kind == "lognormal":
        mu, s = lognormal_parameters(float(spec["mean"]), float(spec["std"]))
        return chaospy.LogNormal(mu, s)
    if kind == "uniform":
        return chaospy.Uniform(float(spec["lower"]), float(spec["upper"]))
    raise ValueError(f"unknown distribution {kind!r}; allowed: {', '.join(DISTRIBUTIONS)}")


def make_joint(inputs: Sequence[Mapping]):
    """The joint (independent) chaospy distribution of a list of input mappings."""
    import chaospy

    return chaospy.J(*[make_distribution(s) for s in inputs])


def to_inputs(unit: np.ndarray, inputs: Sequence[Mapping]) -> np.ndarray:
    """Map points of the unit cube (0, 1)^d, shape (n, d), to input values (n, d) by inverse CDFs.

    The normal quantile is ``scipy.special.ndtri``, with the same operations as
    ``scipy.stats.norm.ppf`` / ``lognorm.ppf`` (equal to them bit for bit,
    tested) without importing scipy.stats (a second of CPU at start-up).
    """
    from scipy.special import ndtri

    unit = np.asarray(unit, dtype=float)
    out = np.empty_like(unit)
    for j, spec in enumerate(inputs):
        u = unit[:, j]
        kind = spec["distribution"]
        if kind == "normal":
            out[:, j] = ndtri(u) * float(spec["std"]) + float(spec["mean"])
        elif kind == "lognormal":
            mu, s = lognormal_parameters(float(spec["mean"]), float(spec["std"]))
            out[:, j] = np.exp(s * ndtri(u)) * math.exp(mu) + 0.0
        elif kind == "uniform":
            out[:, j] = spec["lower"] + u * (spec["upper"] - spec["lower"])
        else:
            raise ValueError(f"unknown distribution {kind!r}; allowed: {', '.join(DISTRIBUTIONS)}")
    return out


def widen(unit: np.ndarray, inputs: Sequence[Mapping], spread: float) -> np.ndarray:
    """Unit-cube points whose standard-normal coordinate is scaled by ``spread``, per normal or log-normal input.

    ``u -> Phi(spread * Phi^-1(u))``: mapped by :func:`to_inputs`, the points
    follow the input's distribution with its Gaussian coordinate ``spread``
    times as wide (a log-normal input: ``ln X`` wider about its mean), so a
    collocation design reaches the tails sooner. Uniform inputs are unchanged.

    >>> import numpy as np
    >>> from scipy import stats
    >>> u = widen(np.array([[0.2, 0.1], [0.9, 0.1]]), [{"distribution": "normal"}, {"distribution": "uniform"}], 2.0)
    >>> np.round(stats.norm.ppf(u[:, 0]) / stats.norm.ppf([0.2, 0.9]), 12), u[:, 1]
    (array([2., 2.]), array([0.1, 0.1]))
    """
    from scipy.special import ndtr, ndtri

    out = np.array(unit, dtype=float)
    if spread == 1.0:
        return out
    for j, spec in enumerate(inputs):
        if spec["distribution"] in ("normal", "lognormal"):
            out[:, j] = ndtr(spread * ndtri(out[:, j]))
    return out


def standard_coordinates(x: np.ndarray, inputs: Sequence[Mapping]) -> np.ndarray:
    """Input values (n, d) in standard coordinates (n, d): Gaussian for (log-)normal, [0, 1] for uniform inputs.

    >>> specs = [{"distribution": "normal", "mean": 2.0, "std": 0.5}, {"distribution": "uniform", "lower": 1.0, "upper": 3.0}]
    >>> standard_coordinates(np.array([[3.0, 1.5]]), specs).tolist()
    [[2.0, 0.25]]
    """
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    for j, spec in enumerate(inputs):
        loc, scale, log = _affine(spec)
        v = x[..., j]
        if log:
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.log(v)
        out[..., j] = (v - loc) / scale
    return out


def from_standard(z: np.ndarray, inputs: Sequence[Mapping]) -> np.ndarray:
    """The inverse of :func:`standard_coordinates`: standard coordinates (n, d) to input values (n, d).

    >>> specs = [{"distribution": "lognormal", "mean": 10.0, "std": 1.5}]
    >>> bool(np.allclose(from_standard(standard_coordinates(np.array([[7.0]]), specs), specs), 7.0))
    True
    """
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    for j, spec in enumerate(inputs):
        loc, scale, log = _affine(spec)
        v = loc + scale * z[..., j]
        out[..., j] = np.exp(v) if log else v
    return out


def _affine(spec: Mapping) -> tuple[float, float, bool]:
    """(loc, scale, logarithmic) of the map from an input value to its standard coordinate."""
    kind = spec["distribution"]
    if kind == "normal":
        return float(spec["mean"]), float(spec["std"]), False
    if kind == "lognormal":
        mu, s = lognormal_parameters(float(spec["mean"]), float(spec["std"]))
        return mu, s, True
    if kind == "uniform":
        return float(spec["lower"]), float(spec["upper"]) - float(spec["lower"]), False
    raise ValueError(f"unknown distribution {kind!r}; allowed: {', '.join(DISTRIBUTIONS)}")
