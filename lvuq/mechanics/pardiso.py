"""A thin ctypes binding of MKL PARDISO with the phases kept apart.

PARDISO splits a sparse direct solve into analysis (fill-reducing ordering
and symbolic factorisation, phase 11), numerical factorisation (phase 22)
and forward/backward substitution (phase 33). The Newton tangents of one
mesh share one sparsity pattern, so :class:`Pardiso` runs the analysis once
per pattern and only the numerical factorisation per matrix; the pattern is
checked (shape, nnz, a hash of the indices) before every factorisation.

The library is ``libmkl_rt`` from the ``mkl`` wheel (PyPI); :func:`available`
says whether it can be loaded. Threads follow MKL's usual controls
(``MKL_NUM_THREADS``, else ``OMP_NUM_THREADS``).

The fill-reducing ordering (METIS nested dissection, about half of an
analysis: 0.35 of 0.70 s for the symmetric part of an lv-medium P2 tangent)
depends on the pattern only: :class:`Pardiso` keeps the permutation PARDISO
computed (``iparm[4] = 2``) per pattern and type class (symmetric or not),
in the process and on disk, and hands it back (``iparm[4] = 1``) to the
next analysis of that pattern - a second handle of the process (Cholesky
and LDL^T of one tangent) or a new worker process. The disk cache is
``pardiso`` of :func:`lvuq.cachedir.cache_dir` (``~/.cache/lvuq/pardiso``
by default; ``LVUQ_CACHE_DIR=off`` disables it); a file that is not a permutation of
the right length is ignored and replaced. PARDISO's ordering is
deterministic, so the factors are the same either way.

``Pardiso(single=True)`` keeps single-precision factors (``iparm[27]``:
matrix, right-hand side and solution in float32; half the memory, about
half the time of factorisation and substitution), for use as a
preconditioner.

The matrix type is real structurally symmetric (``mtype = 1``): FE tangents
have a symmetric pattern even when the follower pressure makes their values
non-symmetric; this type pivots on the diagonal with pivot perturbation
(``1e-13``) corrected by iterative refinement, as SuperLU with
``diag_pivot_thresh = 0`` does in :mod:`lvuq.mechanics.linsolve`.
"""

from __future__ import annotations

import ctypes
import glob
import hashlib
import os
import sys
import time
from ctypes.util import find_library
from pathlib import Path

import numpy as np
import scipy.sparse as sp

__all__ = ["Pardiso", "PardisoError", "SymmetricPart", "available"]

_LIB = None
_LIB_ERROR: str | None = None

_ERRORS = {
    -1: "input inconsistent", -2: "not enough memory", -3: "reordering problem",
    -4: "zero pivot, numerical factorization or iterative refinement problem",
    -5: "unclassified (internal) error", -6: "reordering failed", -7: "diagonal matrix is singular",
    -8: "32-bit integer overflow problem", -9: "not enough memory for OOC", -10: "error opening OOC files",
    -11: "read/write error with OOC files", -12: "pardiso_64 called from 32-bit library",
}


class PardisoError(RuntimeError):
    """A PARDISO error code, with MKL's meaning."""

    def __init__(self, code: int, phase: int):
        super().__init__(f"PARDISO phase {phase}: error {code} ({_ERRORS.get(code, 'unknown')})")
        self.code = code


def _candidates():
    """The paths to try for libmkl_rt, in order: ``LVUQ_MKL_RT``, the environment's own (the ``mkl`` wheel),
    then the system's. Lazily: the system's search (``ctypes.util.find_library``, which runs ldconfig and
    gcc in subprocesses) runs only when no earlier path loads."""
    if os.environ.get("LVUQ_MKL_RT"):
        yield os.environ["LVUQ_MKL_RT"]
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        yield from sorted(glob.glob(os.path.join(prefix, "lib", "libmkl_rt.so*")), key=len)
        yield from sorted(glob.glob(os.path.join(prefix, "Library", "bin", "mkl_rt*.dll")), key=len)
    found = find_library("mkl_rt")
    if found:
        yield found


def _library():
    global _LIB, _LIB_ERROR
    if _LIB is None and _LIB_ERROR is None:
        for path in _candidates():
            try:
                lib = ctypes.CDLL(path)
                lib.pardiso.restype = None
                _LIB = lib
                break
            except (OSError, AttributeError):
                continue
        else:
            _LIB_ERROR = "libmkl_rt not found (pip install mkl, or set LVUQ_MKL_RT)"
    if _LIB is None:
        raise ImportError(_LIB_ERROR)
    return _LIB


def available() -> bool:
    """Whether MKL PARDISO can be loaded."""
    try:
        _library()
    except ImportError:
        return False
    return True


_int_p = ctypes.POINTER(ctypes.c_int32)

_PERMS: dict[str, np.ndarray] = {}  # pattern key -> fill-reducing permutation (this process)


def _perm_dir() -> Path | None:
    """The folder of the on-disk ordering cache (None: disabled or nowhere writable)."""
    from lvuq.cachedir import cache_dir

    return cache_dir("pardiso")


def _load_perm(key: str, n: int) -> np.ndarray | None:
    perm = _PERMS.get(key)
    if perm is not None:
        return perm
    from lvuq.cachedir import load_array

    perm = load_array("pardiso", key)
    if perm is None or perm.dtype != np.int32 or perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
        return None  # not this pattern's permutation: recomputed and overwritten
    _PERMS[key] = perm
    return perm


def _save_perm(key: str, perm: np.ndarray) -> None:
    from lvuq.cachedir import save_array

    _PERMS[key] = perm
    save_array("pardiso", key, perm)  # atomic: concurrent workers write the same content


class Pardiso:
    """MKL PARDISO for real matrices with a fixed, structurally symmetric sparsity pattern.

    Methods
    -------
    factor(A)
        Numerical factorisation of the CSR matrix ``A`` (the analysis first,
        when the pattern is new).
    solve(b)
        Solve with the last factors; ``b`` of shape (n,) or (n, k).

    Attributes
    ----------
    analyses, factorizations : int
        How often each phase ran.
    perturbed_pivots : int
        Of the last factorisation (``iparm[13]``).
    """

    def __init__(self, mtype: int = 1, refinement_steps: int = 0, single: bool = False):
        self._lib = _library()
        self.mtype = int(mtype)
        self.dtype = np.float32 if single else np.float64
        self.pt = np.zeros(64, dtype=np.int64)  # internal solver memory pointer
        self.iparm = np.zeros(64, dtype=np.int32)
        self.iparm[0] = 1  # no solver defaults: the values below
        self.iparm[1] = 2  # METIS nested-dissection ordering
        self.iparm[7] = refinement_steps  # 0: two refinement steps only after perturbed pivots
        self.iparm[9] = 13  # pivot perturbation 1e-13
        self.iparm[10] = 1 if mtype == 11 else 0  # scaling (non-symmetric type only)
        self.iparm[12] = 1 if mtype == 11 else 0  # weighted matching (non-symmetric type only)
        self.iparm[27] = 1 if single else 0  # single-precision factors and substitutions (matrix, b, x in float32)
        self.iparm[34] = 1  # zero-based indices
        self._perm = np.zeros(0, dtype=np.int32)  # the fill-reducing permutation of the pattern (phase 11)
        self._pattern = None
        self._n = 0
        self._data = None
        self.analyses = 0
        self.factorizations = 0
        self.perturbed_pivots = 0
        self.factor_seconds = 0.0  # CPU time (calling thread) of the last numerical factorisation (phase 22 alone)

    def _call(self, phase: int, data, b=None, x=None, nrhs: int = 1) -> None:
        err = ctypes.c_int32(0)
        indptr, indices = self._pattern[0], self._pattern[1]
        null = ctypes.c_void_p()
        self._lib.pardiso(
            self.pt.ctypes.data_as(ctypes.c_void_p),
            ctypes.byref(ctypes.c_int32(1)),  # maxfct
            ctypes.byref(ctypes.c_int32(1)),  # mnum
            ctypes.byref(ctypes.c_int32(self.mtype)),
            ctypes.byref(ctypes.c_int32(phase)),
            ctypes.byref(ctypes.c_int32(self._n)),
            data.ctypes.data_as(ctypes.c_void_p) if data is not None else null,
            indptr.ctypes.data_as(_int_p),
            indices.ctypes.data_as(_int_p),
            self._perm.ctypes.data_as(_int_p) if self._perm.size else null,
            ctypes.byref(ctypes.c_int32(nrhs)),
            self.iparm.ctypes.data_as(_int_p),
            ctypes.byref(ctypes.c_int32(0)),  # msglvl
            b.ctypes.data_as(ctypes.c_void_p) if b is not None else null,
            x.ctypes.data_as(ctypes.c_void_p) if x is not None else null,
            ctypes.byref(err),
        )
        if err.value != 0:
            raise PardisoError(err.value, phase)

    def _set_pattern(self, A: sp.csr_matrix) -> None:
        key = (A.shape, A.nnz, hashlib.blake2b(A.indices.view(np.uint8), digest_size=16).digest())
        if self._pattern is not None and self._pattern[2] == key:
            return
        self.release()
        self._n = int(A.shape[0])
        self._pattern = (A.indptr.astype(np.int32), A.indices.astype(np.int32), key)
        h = hashlib.blake2b(digest_size=16)
        for part in (b"sym" if self.mtype in (2, -2) else b"gen", self._pattern[0], self._pattern[1]):
            h.update(part)
        perm_key = h.hexdigest()
        cached = _load_perm(perm_key, self._n)
        self.iparm[4] = 1 if cached is not None else 2  # use the given ordering / return the computed one
        self._perm = cached.copy() if cached is not None else np.zeros(self._n, dtype=np.int32)
        self._call(11, np.ascontiguousarray(A.data, dtype=self.dtype))
        if cached is None:
            _save_perm(perm_key, self._perm.copy())
        self.ordering_reused = cached is not None
        self.analyses += 1

    def factor(self, A: sp.csr_matrix) -> None:
        """Numerical factorisation of ``A`` (CSR, sorted indices); the analysis is reused for the same pattern."""
        if not (sp.issparse(A) and A.format == "csr"):
            A = sp.csr_matrix(A)
        if not A.has_sorted_indices:
            A = A.sorted_indices()
        self._set_pattern(A)
        self._data = np.ascontiguousarray(A.data, dtype=self.dtype)
        t0 = time.thread_time()
        self._call(22, self._data)
        self.factor_seconds = time.thread_time() - t0
        self.factorizations += 1
        self.perturbed_pivots = int(self.iparm[13])

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve with the last factors (float64 in and out, whatever the precision of the factors)."""
        if self._data is None:
            raise RuntimeError("Pardiso.solve before factor")
        b = np.asfortranarray(b, dtype=self.dtype)
        x = np.empty_like(b)
        self._call(33, self._data, b, x, 1 if b.ndim == 1 else b.shape[1])
        x = x.astype(np.float64, copy=False)
        return x if b.ndim == 1 else np.ascontiguousarray(x)

    def release(self) -> None:
        """Free PARDISO's memory (factors and analysis)."""
        if self._pattern is not None:
            try:
                self._call(-1, None)
            except PardisoError:  # pragma: no cover - nothing to free
                pass
        self._pattern = None
        self._data = None

    def __del__(self):
        try:
            self.release()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


class SymmetricPart:
    """Upper triangle of ``(A + A^T) / 2`` (the input of a symmetric type) for CSR matrices of one
    structurally symmetric pattern, by two gathers; ``ValueError`` for a pattern that is not symmetric."""

    def __init__(self, A: sp.csr_matrix):
        n, nnz = A.shape[0], A.nnz
        # int32 entry numbers and rows (half the memory of float64 / int64: P2 lv-medium has 6.4 million entries)
        rows = np.repeat(np.arange(n, dtype=np.int32), np.diff(A.indptr))
        P = sp.csr_matrix((np.arange(nnz, dtype=np.int32), A.indices, A.indptr), shape=A.shape)
        PT = P.T.tocsr()
        PT.sort_indices()
        if not (np.array_equal(PT.indptr, A.indptr) and np.array_equal(PT.indices, A.indices)):
            raise ValueError("pattern not structurally symmetric")
        self.up = np.flatnonzero(A.indices >= rows)
        self.up_t = PT.data[self.up].astype(np.intp)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[self.up], minlength=n))])
        self.indices = A.indices[self.up]
        self.key = (A.shape, nnz, A.indptr.tobytes().__hash__(), A.indices.tobytes().__hash__())

    def __call__(self, A: sp.csr_matrix) -> sp.csr_matrix:
        data = 0.5 * (A.data[self.up] + A.data[self.up_t])
        return sp.csr_matrix((data, self.indices, self.indptr), shape=A.shape)
