"""Sparse direct factorisations of real symmetric matrices ``K + sigma B`` on one fixed pattern.

The G* solvers (:mod:`.realkrylov`, :func:`.pencil.static_schur`) factor the real symmetric
(in general indefinite) matrices ``K_pp + sigma B_pp`` for a few real ``sigma >= 0``. Two
interchangeable backends, chosen at run time (:func:`symmetric_backend`):

- ``"pardiso"``: Intel MKL PARDISO (Cholesky, ``mtype = 2``, while the matrices are positive
  definite; Bunch–Kaufman LDL^T, ``mtype = -2``, from the first one that is not; METIS
  nested-dissection ordering), called through ``ctypes`` on ``libmkl_rt`` from the ``mkl``
  wheel (``pip install foamlab[fast]``). One symbolic analysis serves every
  ``sigma``; MKL's sequential threading layer makes every factorisation and solve
  bit-reproducible.
- ``"scipy"``: SuperLU (always available): LU of the real matrix with symmetric-mode diagonal
  pivots on a minimum-degree ordering of ``A^T + A`` chosen once, threshold pivoting where the
  residual asks for it.

``FOAMLAB_GSTAR_BACKEND`` (``auto`` (default), ``pardiso``, ``scipy``) overrides the choice;
``pardiso`` where MKL is not importable is an error. Shapes: ``m`` dofs, CSC/CSR ``[m, m]``
inputs, right-hand sides ``[m]`` or ``[m, k]``.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.metadata
import os
import threading

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

BACKENDS = ("pardiso", "scipy")
ENV_VAR = "FOAMLAB_GSTAR_BACKEND"

#: Relative residual above which a factorisation is not trusted (``solve`` callers check it).
RESIDUAL_TOL = 1e-10


@functools.lru_cache(maxsize=1)
def _mkl():
    """``libmkl_rt`` from the installed ``mkl`` wheel, set to LP64 and sequential, or ``None``."""
    try:
        dist = importlib.metadata.distribution("mkl")
    except importlib.metadata.PackageNotFoundError:
        return None
    paths = sorted(str(dist.locate_file(f)) for f in (dist.files or [])
                   if f.name.startswith("libmkl_rt.so"))
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
            lib.MKL_Set_Interface_Layer.argtypes = [ctypes.c_int]
            lib.MKL_Set_Interface_Layer(0)  # LP64: 32-bit integers
            lib.MKL_Set_Threading_Layer.argtypes = [ctypes.c_int]
            lib.MKL_Set_Threading_Layer(1)  # MKL_THREADING_SEQUENTIAL: reproducible, no OpenMP
            lib.pardisoinit.restype = None
            lib.pardiso.restype = None
            return lib
        except (OSError, AttributeError):
            continue
    return None


def pardiso_available() -> bool:
    """Whether MKL PARDISO can be loaded (the ``mkl`` wheel is installed)."""
    return _mkl() is not None


def symmetric_backend(requested: str | None = None) -> str:
    """The backend to use: ``requested``, else ``$FOAMLAB_GSTAR_BACKEND``, else ``"auto"``
    (PARDISO where available, SuperLU otherwise)."""
    name = (requested or os.environ.get(ENV_VAR, "") or "auto").strip().lower()
    if name == "auto":
        return "pardiso" if pardiso_available() else "scipy"
    if name not in BACKENDS:
        raise ValueError(f"{ENV_VAR} / backend must be 'auto', 'pardiso' or 'scipy', "
                         f"got {name!r}")
    if name == "pardiso" and not pardiso_available():
        raise ValueError("backend 'pardiso' needs the mkl package (pip install foamlab[fast])")
    return name


def _as_csr(a):
    """A symmetric sparse matrix as CSR; a CSC one is reinterpreted (its transpose), not
    converted."""
    if sp.issparse(a) and a.format == "csc":
        return sp.csr_matrix((a.data, a.indices, a.indptr), shape=a.shape)
    return sp.csr_matrix(a)


def symmetric_pattern(kmat, bmat):
    """``(indptr, indices, kdata, bdata)`` of the upper triangle (CSR, sorted, with the full
    diagonal stored) of the union pattern of the symmetric ``kmat`` and ``bmat``."""
    m = kmat.shape[0]
    both = (_as_csr(kmat).astype(np.complex128) + 1j * _as_csr(bmat)).tocsr()
    both.sum_duplicates()
    both.sort_indices()
    rows = np.repeat(np.arange(m), np.diff(both.indptr))
    upper = both.indices >= rows
    has_diag = np.zeros(m, dtype=bool)
    has_diag[rows[both.indices == rows]] = True
    if not has_diag.all():  # PARDISO needs every diagonal entry stored, zero or not
        both = (both + sp.diags(np.where(has_diag, 0.0, 1.0)).astype(np.complex128)).tocsr()
        both.data[np.repeat(~has_diag, np.diff(both.indptr))
                  & (both.indices == np.repeat(np.arange(m), np.diff(both.indptr)))] = 0.0
        both.sort_indices()
        rows = np.repeat(np.arange(m), np.diff(both.indptr))
        upper = both.indices >= rows
    counts = np.bincount(rows[upper], minlength=m)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    data = both.data[upper]
    return indptr, both.indices[upper], data.real.copy(), data.imag.copy()


class SymmetricPencil:
    """Factorisations of ``K + sigma B`` (real symmetric, one pattern) for real ``sigma``.

    ``factor(sigma)`` returns an object with ``solve(rhs)`` (``[m]`` or ``[m, k]``, real) and
    ``residual(rhs, x)``; the backend is fixed at construction (:func:`symmetric_backend`).
    The full symmetric matrices ``k``, ``b`` (CSR) are kept for products.
    """

    def __init__(self, kmat, bmat, backend: str | None = None):
        self.backend = symmetric_backend(backend)
        self.m = kmat.shape[0]
        self.k = _as_csr(kmat)
        self.b = _as_csr(bmat)
        self._impl = None
        if self.backend == "pardiso":
            self._impl = _PardisoAuto(*symmetric_pattern(kmat, bmat), self.m)
        else:
            self._impl = _SuperLUPattern(self.k, self.b)

    def factor(self, sigma: float):
        return self._impl.factor(float(sigma))

    def matrix(self, sigma: float):
        return (self.k + sigma * self.b).tocsr()

    def residual(self, sigma, rhs, x) -> float:
        """``|A x - rhs| / |rhs|`` (Frobenius over columns) for ``A = K + sigma B``."""
        r = self.k @ x + sigma * (self.b @ x) - rhs
        return float(np.linalg.norm(r) / max(np.linalg.norm(rhs), 1e-300))

    def close(self):
        if self._impl is not None:
            self._impl.close()
            self._impl = None


class _SuperLUPattern:
    """SuperLU on a minimum-degree ordering chosen at the first factorisation."""

    def __init__(self, kmat, bmat):
        both = (kmat.astype(np.complex128) + 1j * bmat).tocsc()
        both.sort_indices()
        self._orig = both
        self._order = None

    def factor(self, sigma):
        opts = {"permc_spec": "NATURAL", "diag_pivot_thresh": 0.0,
                "options": {"SymmetricMode": True}}
        orig = self._orig
        a0 = sp.csc_matrix((orig.data.real + sigma * orig.data.imag, orig.indices,
                            orig.indptr), orig.shape)
        if self._order is None:
            lu = spla.splu(a0, **{**opts, "permc_spec": "MMD_AT_PLUS_A"})
            self._order = np.argsort(lu.perm_c)
            c = orig[self._order][:, self._order].tocsc()
            c.sort_indices()
            self._perm = (c.indices, c.indptr, c.data.real.copy(), c.data.imag.copy())
            self._inverse = np.argsort(self._order)
            fac = _SuperLUFactor(lu, None, None)
        else:
            ind, ptr, kd, bd = self._perm
            a = sp.csc_matrix((kd + sigma * bd, ind, ptr), orig.shape)
            try:
                fac = _SuperLUFactor(spla.splu(a, **opts), self._order, self._inverse)
            except RuntimeError:  # exactly singular pivot: threshold pivoting below
                fac = None
        # diagonal pivots on an indefinite matrix can be unstable: check, redo with pivoting
        probe = np.ones(orig.shape[0])
        ok = fac is not None
        if ok:
            x = fac.solve(probe)
            r = a0 @ x - probe
            ok = bool(np.all(np.isfinite(x))) and np.linalg.norm(r) <= RESIDUAL_TOL * (
                np.linalg.norm(probe) + abs(a0).max() * np.linalg.norm(x))
        if not ok:
            fac = _SuperLUFactor(spla.splu(a0, permc_spec="MMD_AT_PLUS_A",
                                           diag_pivot_thresh=1.0), None, None)
        return fac

    def close(self):
        pass


class _SuperLUFactor:
    def __init__(self, lu, order, inverse):
        self.lu, self.order, self.inverse = lu, order, inverse

    def solve(self, rhs):
        rhs = np.asarray(rhs, dtype=np.float64)
        if self.order is None:
            return self.lu.solve(np.ascontiguousarray(rhs))
        return self.lu.solve(np.ascontiguousarray(rhs[self.order]))[self.inverse]


_INT = ctypes.c_int32
_PTR = ctypes.c_void_p


def _ref(value):
    return ctypes.byref(_INT(value))


class _PardisoPattern:
    """One PARDISO handle: symbolic analysis once, numerical factorisation per ``sigma``.

    Solves go through the handle's current factorisation; ``factor`` returns a view bound to
    that factorisation (a later ``factor`` replaces it, which the solvers never need to undo).
    """

    def __init__(self, indptr, indices, kdata, bdata, m, mtype, perm=None, analyse=True):
        self.MTYPE = mtype  # 2: symmetric positive definite, -2: symmetric indefinite
        lib = _mkl()
        self._lib = lib
        self.m = m
        self._ia = np.ascontiguousarray(indptr, dtype=np.int32)
        self._ja = np.ascontiguousarray(indices, dtype=np.int32)
        self._kd, self._bd = kdata, bdata
        self._a = np.ascontiguousarray(kdata, dtype=np.float64).copy()
        self._pt = np.zeros(64, dtype=np.int64)
        self._iparm = np.zeros(64, dtype=np.int32)
        lib.pardisoinit(self._pt.ctypes.data_as(_PTR), _ref(self.MTYPE),
                        self._iparm.ctypes.data_as(_PTR))
        ip = self._iparm
        ip[0] = 1    # iparm set by the caller
        ip[1] = 2    # METIS nested dissection
        # the fill-reducing permutation: returned by the analysis (2), or the one given (1),
        # which skips METIS (0.28 s instead of 0.73 s on a 2D N = 10^5 pattern)
        ip[4] = 2 if perm is None else 1
        self.perm = (np.zeros(m, dtype=np.int32) if perm is None
                     else np.array(perm, dtype=np.int32))
        # iterative refinement: none on an exact factorisation (Cholesky, or LDL^T without
        # perturbed pivots), two steps where pivots were perturbed (0 = MKL's automatic
        # choice; a positive value refines every solve, which measured 2.6x slower solves)
        ip[7] = 0
        ip[9] = 13   # pivot perturbation 1e-13
        ip[10] = 0   # no scaling (symmetric indefinite: scaling only with weighted matching)
        ip[12] = 0   # no weighted matching
        ip[20] = 1   # Bunch–Kaufman 1x1 / 2x2 pivoting
        ip[26] = 0   # no matrix checker
        ip[34] = 1   # zero-based indices
        self._lock = threading.Lock()
        self._factored = None
        self._alive = True
        self._analysed = False
        # the fixed arguments' addresses, made once (a call costs ~20 ctypes conversions
        # otherwise, a tenth of a small matrix's factorisation)
        self._dummy = np.zeros(1)
        self._phase, self._nrhs, self._err = _INT(0), _INT(1), _INT(0)
        self._args_head = (_PTR(self._pt.ctypes.data), _ref(1), _ref(1), _ref(self.MTYPE),
                           ctypes.byref(self._phase), _ref(self.m), _PTR(self._a.ctypes.data),
                           _PTR(self._ia.ctypes.data), _PTR(self._ja.ctypes.data),
                           _PTR(self.perm.ctypes.data), ctypes.byref(self._nrhs),
                           _PTR(self._iparm.ctypes.data), _ref(0))
        if analyse:
            self._call(11)
            self._analysed = True

    def _call(self, phase, b=None, nrhs=1):
        if b is None:
            b = x = self._dummy
        else:
            x = np.empty_like(b)
        self._phase.value = phase
        self._nrhs.value = nrhs
        self._err.value = 0
        self._lib.pardiso(*self._args_head, _PTR(b.ctypes.data), _PTR(x.ctypes.data),
                          ctypes.byref(self._err))
        if self._err.value != 0:
            raise RuntimeError(f"PARDISO phase {phase} failed with error {self._err.value}")
        return x

    def factor(self, sigma):
        with self._lock:
            self._a[:] = self._kd + sigma * self._bd
            self._call(22)
            self._factored = sigma
        return _PardisoFactor(self, sigma)

    def factor_values(self, data) -> bool:
        """Factor the matrix with values ``data`` on the pattern (the analysis done at the
        first call); False where PARDISO reports a pivot that is not positive (Cholesky) or
        a singular matrix, and then no factor is held."""
        with self._lock:
            self._a[:] = data
            self._factored = None
            try:
                if not self._analysed:
                    self._call(11)
                    self._analysed = True
                self._call(22)
            except RuntimeError:
                return False
            self._factored = "values"
        return True

    def solve_current(self, rhs):
        """Solve with the factor :meth:`factor_values` made."""
        one = rhs.ndim == 1
        b = np.asfortranarray(rhs.reshape(self.m, -1))
        with self._lock:
            x = self._call(33, b, nrhs=b.shape[1])
        return x[:, 0] if one else x

    def solve(self, sigma, rhs):
        rhs = np.asarray(rhs, dtype=np.float64)
        one = rhs.ndim == 1
        b = np.asfortranarray(rhs.reshape(self.m, -1))
        with self._lock:
            if self._factored != sigma:
                self._a[:] = self._kd + sigma * self._bd
                self._call(22)
                self._factored = sigma
            x = self._call(33, b, nrhs=b.shape[1])
        return x[:, 0] if one else x

    def close(self):
        if self._alive:
            self._alive = False
            with self._lock:
                self._call(-1)

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


class _PardisoAuto:
    """Cholesky (``mtype = 2``) while the matrices are positive definite (a relaxed packing,
    ``sigma > 0`` or translations fixed), Bunch–Kaufman LDL^T (``mtype = -2``) from the first
    one that is not (PARDISO reports a non-positive pivot), for every later ``sigma``."""

    def __init__(self, indptr, indices, kdata, bdata, m):
        self._args = (indptr, indices, kdata, bdata, m)
        self._spd = _PardisoPattern(*self._args, 2)
        self._indef = None

    def factor(self, sigma):
        if self._indef is None:
            try:
                return self._spd.factor(sigma)
            except RuntimeError:  # not positive definite
                self._spd.close()
                self._indef = _PardisoPattern(*self._args, -2, perm=self._spd.perm)
        return self._indef.factor(sigma)

    def close(self):
        for impl in (self._spd, self._indef):
            if impl is not None:
                impl.close()


class _PardisoFactor:
    def __init__(self, pattern, sigma):
        self._pattern, self.sigma = pattern, sigma

    def solve(self, rhs):
        return self._pattern.solve(self.sigma, rhs)


class SymmetricFactor:
    """Factorisations of real symmetric matrices on one fixed sparsity pattern, with a
    positive-definiteness test: the quasistatic integrator's Hessians (one pattern per pair
    list: every listed pair's block stored, zero where the pair does not touch, so the
    symbolic analysis is done once per pattern and every later matrix costs one numerical
    factorisation).

    The pattern is the upper triangle in CSR (``indptr``, ``indices``: sorted, every diagonal
    entry stored); :meth:`factor` takes the values in that order and returns whether the
    matrix is positive definite, keeping its factor for :meth:`solve` when it is. Backends
    (:func:`symmetric_backend`): ``"pardiso"``, Cholesky (``mtype = 2``) with the analysis
    (METIS) done once, a failed factorisation (a pivot that is not positive) meaning "not
    positive definite"; ``"scipy"``, SuperLU with diagonal pivots on a minimum-degree
    ordering chosen at the first factorisation, positive definite where every pivot is
    positive (Sylvester's law of inertia). Both are deterministic.
    """

    def __init__(self, indptr, indices, m: int, backend: str | None = None):
        self.backend = symmetric_backend(backend)
        self.m = int(m)
        self.indptr = np.ascontiguousarray(indptr, dtype=np.int32)
        self.indices = np.ascontiguousarray(indices, dtype=np.int32)
        self._ok = False
        if self.backend == "pardiso":
            self._impl = _PardisoPattern(self.indptr, self.indices,
                                         np.zeros(self.indices.shape[0]),
                                         np.zeros(self.indices.shape[0]), self.m, 2,
                                         analyse=False)
        else:
            self._impl = None
            # the full matrix's CSC pattern, each entry named by its upper-triangle source
            ids = self.full(np.arange(1.0, self.indices.shape[0] + 1.0))
            ids.sort_indices()
            # the ordering: minimum degree on the pattern alone (a diagonally dominant
            # stand-in, so that the pivots stay on the diagonal), fixed for every later
            # matrix: a factorisation depends on the pattern and the values only
            stand = ids.copy()
            stand.data = np.where(ids.indices == np.repeat(np.arange(self.m),
                                                             np.diff(ids.indptr)),
                                  float(self.m) + 1.0, -1.0 / max(self.m, 1))
            lu = spla.splu(stand, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            self._order = np.argsort(lu.perm_c)
            self._inverse = lu.perm_c.copy()
            c = ids[self._order][:, self._order].tocsc()
            c.sort_indices()
            self._permuted = (c.indices, c.indptr, c.data.astype(np.int64) - 1)
            self._lu = None

    def full(self, data):
        """The full symmetric matrix (CSC) of upper-triangle values ``data``."""
        up = sp.csr_matrix((np.asarray(data, dtype=np.float64), self.indices, self.indptr),
                           shape=(self.m, self.m))
        low = up.T.tocsr()
        low.setdiag(0.0)
        return (up + low).tocsc()

    def factor(self, data) -> bool:
        """Factor the matrix with upper-triangle values ``data``; True if positive definite
        (its factor then serves :meth:`solve`), False otherwise (singular or indefinite)."""
        data = np.asarray(data, dtype=np.float64)
        if self._impl is not None:
            self._ok = self._impl.factor_values(data)
            return self._ok
        try:
            ind, ptr, src = self._permuted
            a = sp.csc_matrix((data[src], ind, ptr), shape=(self.m, self.m))
            self._lu = spla.splu(a, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                 options={"SymmetricMode": True})
        except RuntimeError:  # exactly singular
            self._lu = None
            self._ok = False
            return False
        lu = self._lu
        self._ok = bool(np.array_equal(lu.perm_r, lu.perm_c)
                        and (lu.U.diagonal() > 0.0).all())
        return self._ok

    def solve(self, rhs):
        """``A^-1 rhs`` for the last factored matrix (which must be positive definite)."""
        if not self._ok:
            raise RuntimeError("SymmetricFactor.solve: no positive definite factor")
        rhs = np.ascontiguousarray(rhs, dtype=np.float64)
        if self._impl is not None:
            return self._impl.solve_current(rhs)
        return self._lu.solve(np.ascontiguousarray(rhs[self._order]))[self._inverse]

    def close(self):
        if self._impl is not None:
            self._impl.close()
            self._impl = None
