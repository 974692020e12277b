"""What a study group carries besides its samples: the KL basis and the surrogates.

``<study>/kl``: the random field's eigenvalues and retained modes (driver
writes, workers read). ``<study>/surrogates/<qoi>``: the named arrays and the
attributes of a chosen surrogate (a PCE's multi-indices and coefficients, a
Gaussian-process emulator's training inputs and values; driver writes). Plain
arrays and JSON attributes, no pickles; this module knows nothing of
surrogates beyond their arrays (:mod:`lvuq.workflow.analysis` builds them).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Mapping

import numpy as np

from lvuq.errors import StoreError
from lvuq.jsonsafe import to_json
from lvuq.sweep.store import consolidate, open_store, open_study, update_attrs

__all__ = ["has_kl", "read_kl", "write_kl", "read_surrogate", "surrogate_names", "write_surrogates"]


def write_kl(store_path: str | Path, study_name: str, eigenvalues: np.ndarray, modes: np.ndarray,
             attrs: Mapping | None = None) -> None:
    """Store a KL basis in ``<study>/kl`` (driver only).

    ``eigenvalues (rank,)``: all computed, decreasing (rad^2 cm^3); ``modes
    (n_vertices, n_kl)``: the retained eigenfunctions at the vertices; ``n_kl`` in
    the attributes. No pickles.
    """
    root = open_store(store_path, "a")
    g = root.require_group(study_name).require_group("kl")
    ev = np.asarray(eigenvalues, dtype=float)
    md = np.asarray(modes, dtype=float)
    g.create_array("eigenvalues", shape=ev.shape, dtype="float64", dimension_names=["eigen"], overwrite=True)
    g.create_array("modes", shape=md.shape, dtype="float64", dimension_names=["vertex", "kl"],
                   chunks=(min(md.shape[0], 65536), md.shape[1]), overwrite=True)
    g["eigenvalues"][:] = ev
    g["modes"][:] = md
    update_attrs(g, dict(attrs or {}, n_kl=int(md.shape[1])))


def has_kl(store_path: str | Path, study_name: str) -> bool:
    """Whether the study group holds a complete KL basis."""
    if not (Path(store_path) / "zarr.json").is_file():
        return False
    root = open_store(store_path, "r")
    if study_name not in root or "spec_hash" not in root[study_name].attrs:  # no or an unfinished group
        return False
    return "kl" in root[study_name] and "n_kl" in root[study_name]["kl"].attrs


@functools.lru_cache(maxsize=8)
def read_kl(store_path: str, study_name: str, spec_hash: str = "") -> tuple[np.ndarray, np.ndarray, dict]:
    """(eigenvalues (rank,), modes (n_vertices, n_kl), attrs) of a stored KL basis; cached per process.

    ``spec_hash`` is part of the cache key, so a long-lived worker never reuses
    the basis of a deleted and recreated study of the same name.
    """
    g = open_study(store_path, study_name)["kl"]
    return np.asarray(g["eigenvalues"][:]), np.asarray(g["modes"][:]), dict(g.attrs)



#: Dimension names of the arrays of a surrogate (others: ``dim_0``, ``dim_1``, ...).
SURROGATE_DIMS = {"multi_indices": ["term", "input"], "coefficients": ["term"], "z": ["point", "input"],
                  "y": ["point"]}


def write_surrogates(store_path: str | Path, study: str,
                     surrogates: Mapping[str, tuple[Mapping[str, np.ndarray], Mapping]]) -> None:
    """Write ``{qoi: ({array name: array}, attrs)}`` to ``<study>/surrogates/<qoi>`` (driver side; replaces
    old ones). The attributes are written last: a surrogate whose writing was interrupted has none and is
    not read."""
    g = open_study(store_path, study, mode="a")
    sg = g.require_group("surrogates")
    for name, (arrays, attrs) in surrogates.items():
        if name in sg:
            del sg[name]
        q = sg.create_group(name)
        for key, value in arrays.items():
            value = np.asarray(value)
            dtype = "int64" if value.dtype.kind in "iu" else "float64"
            dims = SURROGATE_DIMS.get(key, [f"dim_{i}" for i in range(value.ndim)])
            q.create_array(key, data=value.astype(dtype), dimension_names=dims)
        update_attrs(q, to_json(dict(attrs)))
    consolidate(store_path, study)


def surrogate_names(store_path: str | Path, study: str) -> list[str]:
    """QoIs with a completely written surrogate (attributes present), sorted."""
    g = open_study(store_path, study)
    if "surrogates" not in g:
        return []
    return sorted(k for k, q in g["surrogates"].groups() if "inputs" in q.attrs)


def read_surrogate(store_path: str | Path, study: str, qoi: str) -> tuple[dict[str, np.ndarray], dict]:
    """``({array name: array}, attrs)`` of the surrogate of one QoI."""
    known = surrogate_names(store_path, study)
    if qoi not in known:
        raise StoreError(f"{store_path}/{study}: no surrogate for QoI {qoi!r}; surrogates: "
                         f"{', '.join(known) or 'none (run lvuq analyze first)'}")
    q = open_study(store_path, study)["surrogates"][qoi]
    return {k: np.asarray(a[...]) for k, a in q.arrays()}, dict(q.attrs)
