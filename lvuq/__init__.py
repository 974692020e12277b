"""lvuq: uncertainty quantification of left-ventricle passive mechanics.

The finite-element core (:mod:`lvuq.fem`, :mod:`lvuq.mechanics`) imports only
numpy and scipy; Dask, Zarr and chaospy are imported by the modules that use
them (:mod:`lvuq.sweep`, :mod:`lvuq.uq`).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
