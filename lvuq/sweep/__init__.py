"""lvuq.sweep: sample sequences, the Zarr store, the Dask runner, cluster connections, queries.

The sweep layer runs model evaluations (the LV forward map of :mod:`lvuq.lv`
or an analytic test function) for rows of inputs and records them in the
store; it knows nothing of surrogates (:mod:`lvuq.uq`) or of study files and
reports (:mod:`lvuq.workflow`). Heavy dependencies (dask, zarr, pandas) are
imported by the functions that need them, so importing this package is cheap.
"""

from lvuq.sweep.samples import ROLES, DesignRows, unit_points
from lvuq.sweep.store import STATUS

__all__ = ["ROLES", "STATUS", "DesignRows", "unit_points"]
