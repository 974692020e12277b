"""lvuq.uq: post-processing of studies (PCE surrogates, model selection,
statistics, Sobol indices, QMC check, report).

Importing the package loads only numpy: chaospy, numpoly, scipy, zarr and
matplotlib are imported inside the functions that use them.
"""

from lvuq.uq.analysis import analyze_study, load_surrogate
from lvuq.uq.pce import Surrogate, fit_ols, fit_surrogate, multi_indices, n_terms
from lvuq.uq.sparse import fit_sparse
from lvuq.uq.qmc import qmc_check
from lvuq.uq.report import format_tables, write_report
from lvuq.uq.selection import StudyData, select_surrogates
from lvuq.uq.sobol import sobol_indices
from lvuq.uq.statistics import surrogate_statistics

__all__ = [
    "Surrogate",
    "StudyData",
    "analyze_study",
    "fit_ols",
    "fit_sparse",
    "fit_surrogate",
    "format_tables",
    "load_surrogate",
    "multi_indices",
    "n_terms",
    "qmc_check",
    "select_surrogates",
    "sobol_indices",
    "surrogate_statistics",
    "write_report",
]
