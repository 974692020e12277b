"""lvuq.sweep: sample sequences, the Zarr store, the Dask runner, cluster connections, queries.

The sweep layer runs model evaluations (the LV forward map of :mod:`lvuq.lv`
or an analytic test function) for rows of inputs and records them in the
store; it knows nothing of surrogates (:mod:`lvuq.uq`) or of study files and
reports (:mod:`lvuq.workflow`). Heavy dependencies (dask, zarr, pandas) are
imported by the functions that need them, and the names below on first use,
so importing this package - or one small module of it, such as
:mod:`lvuq.sweep.workerfork`, which ``lvuq run`` needs first - is cheap.
"""

from lvuq.lazy import lazy_names

__all__ = ["ROLES", "STATUS", "DesignRows", "unit_points"]

#: public name -> the module of this package that defines it
_HOME = {"ROLES": "samples", "DesignRows": "samples", "unit_points": "samples", "STATUS": "store"}

__getattr__, __dir__ = lazy_names(__name__, _HOME, __all__)
