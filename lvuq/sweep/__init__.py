"""lvuq.sweep: study files, sample designs, the Zarr store, the Dask runner, queries.

Heavy dependencies (dask, zarr, pandas) are imported by the functions that
need them, so importing this package is cheap.
"""

from lvuq.sweep.design import ROLES, design_rows, role_points, unit_points
from lvuq.sweep.query import load_results, open_dataset, status_counts
from lvuq.sweep.runner import run_study
from lvuq.sweep.store import STATUS, prepare_study, read_arrays, read_attrs, write_sample_result
from lvuq.sweep.studyfile import MODEL_A, DesignSpec, Study, load_study

__all__ = [
    "MODEL_A",
    "ROLES",
    "STATUS",
    "DesignSpec",
    "Study",
    "design_rows",
    "load_results",
    "load_study",
    "open_dataset",
    "prepare_study",
    "read_arrays",
    "read_attrs",
    "role_points",
    "run_study",
    "status_counts",
    "unit_points",
    "write_sample_result",
]
