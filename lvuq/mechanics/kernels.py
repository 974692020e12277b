"""Compiled (numba) element kernels: residual and tangent of the volume term of any law and of the pressure facet term.

The numpy kernels of :mod:`lvuq.mechanics.kernels_numpy` and the laws'
numpy maths stay the reference implementation; these kernels compute the
same sums cell by cell, in one pass, and scatter the local vectors and
matrices straight into the global vector and the CSR data of the free-dof
block (no (m, d, d) temporaries, no second gather of the free block).
``tests/test_kernels.py`` and ``tests/test_laws.py`` check both against each
other to 1e-12 relative, P1 and P2, volume and facet terms, every law.

Laws: the volume loops :func:`volume_residual_loop` / :func:`volume_tangent_loop`
are written once (plain Python) and call a *point function*
``point(Fl, detR, params, S, Cv, Cl, Ci, w1, w2, tangent)``, which fills the
local second Piola stress ``S`` (3, 3) and, with ``tangent``, the tensor
components ``Cv`` (6, 6) of dS/dE at the Voigt pairs :data:`VI`, :data:`VJ`,
from ``Fl = F R``, ``det R`` and the law's packed parameters; ``Cl``, ``Ci``
(for :func:`kinematics`), ``w1``, ``w2`` are scratch (3, 3) matrices (separate
arrays: views of one work array cost two atomic reference counts each). Each law's kernel module (``MaterialLaw.kernel_module``, e.g.
:mod:`lvuq.mechanics.kernels_holzapfel_ogden`) holds its point function,
the loops bound to it (:func:`specialise`: a copy of each loop whose global
``point`` is the law's, so numba compiles the call statically and inlines
it) and two cached wrappers ``volume_residual`` / ``volume_tangent`` calling
them. (A point function passed as a runtime argument or captured by a
closure would make the kernels uncacheable: numba keys a closure's cache by
its captured objects and embeds a function argument's address.) The
loops are not cached themselves; numba invalidates a cache only when
the wrapper's own file changes, so :func:`fast_cache` adds this file to the
wrappers' source stamps (``depends``): editing the loops here recompiles
every law.

Formulation (per quadrature point, in the fiber frame; ``Fl = F R``):

- residual ``f_ai = dx sum_J (Fl S)_iJ Gl_aJ``, ``Gl = grad(phi) R``;
- tangent ``K = dx (Bv^T Cv Bv + delta_ik Gl_a S Gl_b^T)`` with Voigt
  strain-displacement ``Bv`` (engineering shears) and the 6 x 6 material
  tangent ``Cv = dS/dE`` of the law;
- follower pressure ``t = p cof(F) N dA`` and its derivative
  ``dt_i/du_bk = p eps_ikm v_m`` with
  ``v = N_0 (g_1 F_2 - g_2 F_1) + N_1 (g_2 F_0 - g_0 F_2) + N_2 (g_0 F_1 - g_1 F_0)``
  (``F_j`` the columns of F, ``g = grad phi_b``); a dead load ``t = p N dA``
  has no tangent.

Compilation cache: kernels are compiled once per machine with numba's
on-disk cache (``cache=True``). numba writes it next to this file when the
package folder is writable; otherwise (read-only install, container image,
shared site-packages on a cluster) :func:`_cache_dir` points
``NUMBA_CACHE_DIR`` to ``$XDG_CACHE_HOME/lvuq/numba`` (default
``~/.cache/lvuq/numba``), or to a folder in the temporary directory when the
home is not writable either. A ``NUMBA_CACHE_DIR`` set by the user wins.
Importing numba costs about 0.3 s, so this module is imported on the first
assembly, never by ``import lvuq``.
"""

from __future__ import annotations

import os
import tempfile
import types
from pathlib import Path

import numpy as np

__all__ = ["available", "jit", "inline", "kinematics", "specialise", "volume_residual_loop", "volume_tangent_loop",
           "facet_residual", "facet_tangent", "fast_cache", "VI", "VJ"]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".lvuq-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def _cache_dir() -> str | None:
    """Where numba should cache (None: its default, ``__pycache__`` beside this file)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    if _writable(Path(__file__).resolve().parent / "__pycache__"):
        return None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lvuq" / "numba"
    if _writable(base):
        return str(base)
    return str(Path(tempfile.gettempdir()) / f"lvuq-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}")


_CACHE = _cache_dir()
if _CACHE is not None:
    os.environ["NUMBA_CACHE_DIR"] = _CACHE

try:
    import numba as nb
except ImportError:  # pragma: no cover - numba is a dependency; numpy path otherwise
    nb = None


def available() -> bool:
    """Whether numba is installed (the kernels can be used)."""
    return nb is not None


if nb is not None:
    if _CACHE is not None:
        nb.config.CACHE_DIR = _CACHE  # numba read the variable at import if it was imported earlier
    # fastmath without nnan/ninf (NaN marks an inverted element): FMA contraction and reassociation; tangents
    # faster on AVX-512 and on AVX2 code (NUMBA_CPU_NAME=haswell), results equal to 1e-15 (docs/performance.md)
    _FAST = {"contract", "reassoc", "nsz", "arcp"}
    jit = nb.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
    inline = nb.njit(cache=False, nogil=True, error_model="numpy", inline="always", fastmath=_FAST)
else:  # pragma: no cover
    def jit(f):
        return f

    inline = jit


# Voigt pairs (0,0), (1,1), (2,2), (1,2), (0,2), (0,1) (:data:`lvuq.mechanics.material.VOIGT`)
VI = np.array([0, 1, 2, 1, 0, 0], dtype=np.int64)
VJ = np.array([0, 1, 2, 2, 2, 1], dtype=np.int64)


@inline
def kinematics(Fl, detR, Cl, Ci):
    """Fill ``Cl = Fl^T Fl`` and ``Ci = Cl^-1`` (3, 3); return ``(J, ln J)`` with ``J = det(Fl) detR`` (ln J NaN if J <= 0)."""
    for a in range(3):
        for b in range(3):
            Cl[a, b] = Fl[0, a] * Fl[0, b] + Fl[1, a] * Fl[1, b] + Fl[2, a] * Fl[2, b]
    detF = (Fl[0, 0] * (Fl[1, 1] * Fl[2, 2] - Fl[1, 2] * Fl[2, 1])
            - Fl[0, 1] * (Fl[1, 0] * Fl[2, 2] - Fl[1, 2] * Fl[2, 0])
            + Fl[0, 2] * (Fl[1, 0] * Fl[2, 1] - Fl[1, 1] * Fl[2, 0]))
    J = detF * detR
    lnJ = np.log(J) if J > 0.0 else np.nan
    # Cl^-1 = adj(Cl) / det(Cl), det(Cl) = detF^2
    d2 = detF * detF
    Ci[0, 0] = (Cl[1, 1] * Cl[2, 2] - Cl[1, 2] * Cl[2, 1]) / d2
    Ci[0, 1] = (Cl[0, 2] * Cl[2, 1] - Cl[0, 1] * Cl[2, 2]) / d2
    Ci[0, 2] = (Cl[0, 1] * Cl[1, 2] - Cl[0, 2] * Cl[1, 1]) / d2
    Ci[1, 1] = (Cl[0, 0] * Cl[2, 2] - Cl[0, 2] * Cl[2, 0]) / d2
    Ci[1, 2] = (Cl[0, 2] * Cl[1, 0] - Cl[0, 0] * Cl[1, 2]) / d2
    Ci[2, 2] = (Cl[0, 0] * Cl[1, 1] - Cl[0, 1] * Cl[1, 0]) / d2
    Ci[1, 0], Ci[2, 0], Ci[2, 1] = Ci[0, 1], Ci[0, 2], Ci[1, 2]
    return J, lnJ


@inline
def _local_F(R, Gl, U, nb_, Fl):
    for i in range(3):
        for J in range(3):
            s = R[i, J]
            for a in range(nb_):
                s += U[a, i] * Gl[a, J]
            Fl[i, J] = s


def point(Fl, detR, params, S, Cv, Cl, Ci, w1, w2, tangent):  # pragma: no cover - replaced by specialise()
    """The point function a loop calls: each law's copy of the loops binds its own (:func:`specialise`)."""
    raise NotImplementedError


def specialise(loop, law_point):
    """A copy of the generic ``loop`` (:func:`volume_residual_loop` or :func:`volume_tangent_loop`) that calls
    ``law_point``, compiled (not cached: the law's cached wrapper links it)."""
    fn = types.FunctionType(loop.__code__, {**loop.__globals__, "point": law_point}, loop.__name__,
                            loop.__defaults__, loop.__closure__)
    fn.__qualname__ = loop.__qualname__
    return inline(fn)


def volume_residual_loop(u, cell_dofs, R, detR, Gl, dx, params, r, r_abs):
    """Add the material residual of the law ``point`` to ``r`` (n,); its absolute cell contributions to ``r_abs`` (n,) if that is not empty."""
    m, q, nb_ = Gl.shape[0], Gl.shape[1], Gl.shape[2]
    U = np.empty((nb_, 3))
    Fl = np.empty((3, 3))
    S = np.empty((3, 3))
    Cv = np.empty((6, 6))
    Cl, Ci, w1, w2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    P = np.empty((3, 3))
    f = np.empty(3 * nb_)
    mag = r_abs.shape[0] > 0
    for c in range(m):
        for a in range(nb_):
            for i in range(3):
                U[a, i] = u[cell_dofs[c, 3 * a + i]]
        f[:] = 0.0
        for p in range(q):
            _local_F(R[c, p], Gl[c, p], U, nb_, Fl)
            point(Fl, detR[c, p], params, S, Cv, Cl, Ci, w1, w2, False)
            w = dx[c, p]
            for i in range(3):
                for J in range(3):
                    P[i, J] = w * (Fl[i, 0] * S[0, J] + Fl[i, 1] * S[1, J] + Fl[i, 2] * S[2, J])
            for a in range(nb_):
                for i in range(3):
                    f[3 * a + i] += P[i, 0] * Gl[c, p, a, 0] + P[i, 1] * Gl[c, p, a, 1] + P[i, 2] * Gl[c, p, a, 2]
        for e in range(3 * nb_):
            r[cell_dofs[c, e]] += f[e]
            if mag:
                r_abs[cell_dofs[c, e]] += abs(f[e])


def volume_tangent_loop(u, cell_dofs, R, detR, Gl, dx, params, positions, data):
    """Add the material tangent of the law ``point`` to CSR ``data``.

    ``positions`` (m, d*d) int32: position of each local entry in ``data``
    (-1: not kept, a fixed dof; :meth:`~lvuq.fem.assembly.Pattern.cell_positions`).
    """
    m, q, nb_ = Gl.shape[0], Gl.shape[1], Gl.shape[2]
    d = 3 * nb_
    U = np.empty((nb_, 3))
    Fl = np.empty((3, 3))
    S = np.empty((3, 3))
    Cv = np.empty((6, 6))
    Cl, Ci, w1, w2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    Bv = np.empty((6, d))
    CB = np.empty((6, d))
    GS = np.empty((nb_, 3))
    Ke = np.empty((d, d))
    for c in range(m):
        for a in range(nb_):
            for i in range(3):
                U[a, i] = u[cell_dofs[c, 3 * a + i]]
        Ke[:, :] = 0.0
        for p in range(q):
            G = Gl[c, p]
            _local_F(R[c, p], G, U, nb_, Fl)
            point(Fl, detR[c, p], params, S, Cv, Cl, Ci, w1, w2, True)
            w = dx[c, p]
            for a in range(nb_):
                for i in range(3):
                    col = 3 * a + i
                    for al in range(6):
                        M, Jj = VI[al], VJ[al]
                        if al < 3:
                            Bv[al, col] = Fl[i, M] * G[a, M]
                        else:
                            Bv[al, col] = Fl[i, M] * G[a, Jj] + Fl[i, Jj] * G[a, M]
            for al in range(6):
                for col in range(d):
                    s = 0.0
                    for be in range(6):
                        s += Cv[al, be] * Bv[be, col]
                    CB[al, col] = w * s
            for a in range(nb_):
                for N in range(3):
                    GS[a, N] = w * (G[a, 0] * S[0, N] + G[a, 1] * S[1, N] + G[a, 2] * S[2, N])
            for row in range(d):
                for col in range(row, d):
                    s = 0.0
                    for al in range(6):
                        s += Bv[al, row] * CB[al, col]
                    Ke[row, col] += s
            for a in range(nb_):
                for b in range(a, nb_):
                    g = GS[a, 0] * G[b, 0] + GS[a, 1] * G[b, 1] + GS[a, 2] * G[b, 2]
                    for i in range(3):
                        Ke[3 * a + i, 3 * b + i] += g
        for row in range(d):
            for col in range(row + 1, d):
                Ke[col, row] = Ke[row, col]
            # the geometric term above filled only b >= a blocks; make them symmetric too
        base = 0
        for row in range(d):
            for col in range(d):
                pos = positions[c, base + col]
                if pos >= 0:
                    data[pos] += Ke[row, col]
            base += d


@jit
def _facet_F(U, g, nb_, F):
    for i in range(3):
        for J in range(3):
            s = 1.0 if i == J else 0.0
            for a in range(nb_):
                s += U[a, i] * g[a, J]
            F[i, J] = s


@jit
def facet_residual(u, dofs, values, grads, normal_da, scale, follower, r, r_abs):
    """Add the pressure residual ``scale * int cof(F) N . v dA`` (follower) or ``scale * int N . v dA`` (dead)."""
    k, qf, nb_ = values.shape[0], values.shape[1], values.shape[2]
    U = np.empty((nb_, 3))
    F = np.empty((3, 3))
    t = np.empty(3)
    f = np.empty(3 * nb_)
    mag = r_abs.shape[0] > 0
    for c in range(k):
        for a in range(nb_):
            for i in range(3):
                U[a, i] = u[dofs[c, 3 * a + i]]
        f[:] = 0.0
        for p in range(qf):
            N = normal_da[c, p]
            if follower:
                _facet_F(U, grads[c, p], nb_, F)
                # cof(F) columns: F1 x F2, F2 x F0, F0 x F1
                for i in range(3):
                    i1, i2 = (i + 1) % 3, (i + 2) % 3
                    c0 = F[i1, 1] * F[i2, 2] - F[i2, 1] * F[i1, 2]
                    c1 = F[i1, 2] * F[i2, 0] - F[i2, 2] * F[i1, 0]
                    c2 = F[i1, 0] * F[i2, 1] - F[i2, 0] * F[i1, 1]
                    t[i] = scale * (c0 * N[0] + c1 * N[1] + c2 * N[2])
            else:
                for i in range(3):
                    t[i] = scale * N[i]
            for a in range(nb_):
                phi = values[c, p, a]
                for i in range(3):
                    f[3 * a + i] += phi * t[i]
        for e in range(3 * nb_):
            r[dofs[c, e]] += f[e]
            if mag:
                r_abs[dofs[c, e]] += abs(f[e])


@jit
def facet_tangent(u, dofs, values, grads, normal_da, scale, positions, inverse, data):
    """Add the follower-pressure tangent; ``positions`` (k, d*d) in the full pattern, ``inverse`` as in :func:`volume_tangent`."""
    k, qf, nb_ = values.shape[0], values.shape[1], values.shape[2]
    d = 3 * nb_
    U = np.empty((nb_, 3))
    F = np.empty((3, 3))
    v = np.empty(3)
    Ke = np.empty((d, d))
    for c in range(k):
        for a in range(nb_):
            for i in range(3):
                U[a, i] = u[dofs[c, 3 * a + i]]
        Ke[:, :] = 0.0
        for p in range(qf):
            N = normal_da[c, p]
            g_all = grads[c, p]
            _facet_F(U, g_all, nb_, F)
            for b in range(nb_):
                g = g_all[b]
                for i in range(3):
                    v[i] = (N[0] * (g[1] * F[i, 2] - g[2] * F[i, 1]) + N[1] * (g[2] * F[i, 0] - g[0] * F[i, 2])
                            + N[2] * (g[0] * F[i, 1] - g[1] * F[i, 0]))
                for a in range(nb_):
                    s = scale * values[c, p, a]
                    # M_ik = eps_ikm v_m
                    Ke[3 * a + 0, 3 * b + 1] += s * v[2]
                    Ke[3 * a + 0, 3 * b + 2] -= s * v[1]
                    Ke[3 * a + 1, 3 * b + 0] -= s * v[2]
                    Ke[3 * a + 1, 3 * b + 2] += s * v[0]
                    Ke[3 * a + 2, 3 * b + 0] += s * v[1]
                    Ke[3 * a + 2, 3 * b + 1] -= s * v[0]
        base = 0
        for row in range(d):
            for col in range(d):
                pos = inverse[positions[c, base + col]]
                if pos >= 0:
                    data[pos] += Ke[row, col]
            base += d


# ------------------------------------------------------------ cache loading
_FunctionCache = None
if nb is not None:
    try:
        from numba.core.caching import FunctionCache as _FunctionCache
    except ImportError:  # pragma: no cover - numba moved it
        _FunctionCache = None

    if _FunctionCache is not None and hasattr(_FunctionCache, "_load_overload"):

        class _LoadWithoutRefresh(_FunctionCache):
            """numba's on-disk cache, loading without first refreshing the CPU target context.

            numba's ``load_overload`` refreshes the target context before it
            reads the cache: that imports and installs the lowering registries of
            all of numba's supported Python and numpy features (arraymath,
            linalg, random, typed containers, jitclass, ...), ~0.15 s of the
            first solve of a process, although rebuilding a cached kernel only
            links its object code (and the NRT allocator symbols, initialised
            here). A compilation refreshes the context itself
            (``numba.core.compiler.CompilerBase``); on a cache miss or any error
            this falls back to numba's own path.
            """

            def __init__(self, py_func, depends=()):
                super().__init__(py_func)
                if depends:  # numba's stamp identifies the function's own file; add the files it calls into
                    try:
                        stamps = [self._cache_file._source_stamp]
                        for path in depends:
                            st = os.stat(path)
                            stamps.append((st.st_mtime, st.st_size))
                        self._cache_file._source_stamp = tuple(stamps)
                    except (AttributeError, OSError):  # pragma: no cover - numba changed: its own stamp
                        pass

            def load_overload(self, sig, target_context):
                try:
                    from numba.core.runtime import nrt

                    nrt.rtsys.initialize(target_context)
                    with self._guard_against_spurious_io_errors():
                        data = self._load_overload(sig, target_context)
                except Exception:  # noqa: BLE001 - anything unexpected: numba's own path
                    data = None
                return data if data is not None else super().load_overload(sig, target_context)


@jit
def fiber_frame(field, cells, p1, grads, R, detR, Gl):  # pragma: no cover - compiled
    """The fiber frames of a problem at its quadrature points, in one pass (numpy reference:
    :func:`lvuq.mechanics.problem._frame` of :meth:`lvuq.fem.assembly.Space.interpolate_p1`).

    ``field`` (n_vertices, 9): the vertex fields f, s, n side by side; ``cells`` (m, 4) the cells'
    vertices; ``p1`` (q, 4) the P1 shape functions at the points; ``grads`` (m, q, nb, 3) the
    basis gradients. Out: ``R`` (m, q, 3, 3) with columns f, s, n orthonormalised in that order
    (Gram-Schmidt), ``detR`` (m, q) the sign of det R, ``Gl`` (m, q, nb, 3) = grads @ R.
    """
    m, q, nb = grads.shape[0], grads.shape[1], grads.shape[2]
    v = np.empty(9)
    for c in range(m):
        for k in range(q):
            for j in range(9):
                v[j] = 0.0
            for a in range(4):
                w, row = p1[k, a], cells[c, a]
                for j in range(9):
                    v[j] += w * field[row, j]
            f0, f1, f2 = v[0], v[1], v[2]
            h = 1.0 / np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            f0, f1, f2 = f0 * h, f1 * h, f2 * h
            d = v[3] * f0 + v[4] * f1 + v[5] * f2
            s0, s1, s2 = v[3] - d * f0, v[4] - d * f1, v[5] - d * f2
            h = 1.0 / np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            s0, s1, s2 = s0 * h, s1 * h, s2 * h
            d, e = v[6] * f0 + v[7] * f1 + v[8] * f2, v[6] * s0 + v[7] * s1 + v[8] * s2
            n0, n1, n2 = v[6] - d * f0 - e * s0, v[7] - d * f1 - e * s1, v[8] - d * f2 - e * s2
            h = 1.0 / np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            n0, n1, n2 = n0 * h, n1 * h, n2 * h
            R[c, k, 0, 0], R[c, k, 0, 1], R[c, k, 0, 2] = f0, s0, n0
            R[c, k, 1, 0], R[c, k, 1, 1], R[c, k, 1, 2] = f1, s1, n1
            R[c, k, 2, 0], R[c, k, 2, 1], R[c, k, 2, 2] = f2, s2, n2
            t = (f1 * s2 - f2 * s1) * n0 + (f2 * s0 - f0 * s2) * n1 + (f0 * s1 - f1 * s0) * n2
            detR[c, k] = 1.0 if t > 0.0 else (-1.0 if t < 0.0 else t)  # np.sign (NaN stays NaN)
            for a in range(nb):
                g0, g1, g2 = grads[c, k, a, 0], grads[c, k, a, 1], grads[c, k, a, 2]
                Gl[c, k, a, 0] = g0 * f0 + g1 * f1 + g2 * f2
                Gl[c, k, a, 1] = g0 * s0 + g1 * s1 + g2 * s2
                Gl[c, k, a, 2] = g0 * n0 + g1 * n1 + g2 * n2


def fast_cache(*kernels, depends: tuple = ()) -> None:
    """Load the cached object code of ``kernels`` without refreshing numba's target context (:class:`_LoadWithoutRefresh`).

    ``depends``: files (besides each kernel's own) whose changes invalidate the cache.
    """
    if nb is None or _FunctionCache is None or not hasattr(_FunctionCache, "_load_overload"):
        return
    for kernel in kernels:
        if type(getattr(kernel, "_cache", None)) is _FunctionCache:
            kernel._cache = _LoadWithoutRefresh(kernel.py_func, tuple(depends))


fast_cache(facet_residual, facet_tangent, fiber_frame)
