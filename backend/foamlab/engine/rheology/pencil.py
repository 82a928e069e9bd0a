"""Sparse factorisations of the reduced pencil ``A_pp(omega) = K_pp + i omega B_pp``
(docs/model.md §4).

Shared by the G* solvers (:mod:`.solvers`, :mod:`.krylov`): the reduction that fixes one bubble
per connected cluster (removes the rigid translations exactly), the static Schur complement
``G0 V = K_gg - K_gp K_pp^+ K_pg`` and the LU factorisations of ``A_pp(omega)`` on one fixed
fill-reducing ordering. Shapes: ``m`` reduced particle dofs; sparse matrices ``[m, m]`` CSC,
strain columns ``[m]``. Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303.
"""

from __future__ import annotations

import weakref

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import reverse_cuthill_mckee

from .direct import SymmetricPencil, symmetric_backend
from .matrices import ResponseMatrices


def reduced_blocks(mats: ResponseMatrices, remove_translation: bool, local_order=False):
    """Drop the fixed dofs (one bubble per cluster) when ``remove_translation``.

    ``local_order``: the kept dofs in reverse Cuthill–McKee order of ``K_pp``'s pattern, so
    that coupled dofs lie close in memory (the Schur complement does not depend on the order).
    Measured at 2·10^5 dofs (2D N = 10^5, random placement order): the fused ``K q``, ``B q``
    products of the Krylov solver took 10 ms instead of 26-33 ms on a loaded machine, for
    0.2 s of ordering once. (SuperLU's minimum-degree ordering of the reordered matrix factored
    it 2x slower there, for the same fill: the solvers use it with PARDISO only.)
    """
    if not remove_translation and not local_order:
        return mats.kpp.tocsc(), mats.kpg, mats.bpp.tocsc(), mats.bpg
    free = np.ones(mats.n_dofs, dtype=bool)
    if remove_translation:
        free[mats.fixed_dofs()] = False
    if local_order:
        order = reverse_cuthill_mckee(sp.csr_matrix(mats.kpp), symmetric_mode=True)
        idx = order[free[order]]
    else:
        idx = np.flatnonzero(free)
    kpp = mats.kpp[idx][:, idx].tocsc()
    bpp = mats.bpp[idx][:, idx].tocsc()
    return kpp, mats.kpg[idx], bpp, mats.bpg[idx]


#: ``V G0`` found as a by-product of the real Krylov solver's ``sigma = 0`` pole, by ``id`` of
#: the matrices object (the entry is dropped when that object is collected).
STATIC_CACHE: dict[int, float] = {}


def remember_static(mats: ResponseMatrices, value: float) -> None:
    """Record ``V G0`` of ``mats`` for :func:`static_schur` (module doc)."""
    key = id(mats)
    if key not in STATIC_CACHE:
        STATIC_CACHE[key] = float(value)
        weakref.finalize(mats, STATIC_CACHE.pop, key, None)


def static_schur(mats: ResponseMatrices, backend: str | None = None) -> float:
    """``(K_gg - K_gp K_pp^+ K_pg)`` with translations fixed; the finite limit if singular.

    Reuses the value found by the real Krylov solver's ``sigma = 0`` pole for the same
    matrices object (:data:`STATIC_CACHE`); otherwise factors ``K_pp`` with the
    symmetric backend (:mod:`.direct`: PARDISO's LDL^T where available, else SuperLU), and
    solves a singular system (floppy modes) by the minimum-norm solution.
    """
    if mats.n_dofs == 0:
        return mats.kgg
    cached = STATIC_CACHE.get(id(mats))
    if cached is not None:
        return cached
    kpp, kpg, bpp, _ = reduced_blocks(mats, remove_translation=True)
    if kpp.shape[0] == 0:
        return mats.kgg
    rhs_norm = np.linalg.norm(kpg)
    if rhs_norm == 0.0:
        return mats.kgg
    x = None
    if symmetric_backend(backend) == "pardiso":
        pencil = SymmetricPencil(kpp, bpp, backend="pardiso")
        try:
            x = pencil.factor(0.0).solve(kpg)
            if not np.all(np.isfinite(x)) or pencil.residual(0.0, kpg, x) > 1e-9:
                x = None
        except RuntimeError:  # PARDISO refused the matrix: the paths below decide
            x = None
        finally:
            pencil.close()
        if x is not None:
            return float(mats.kgg - kpg @ x)
    try:
        lu = spla.splu(kpp, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1)
        x = lu.solve(kpg)
        res = np.linalg.norm(kpp @ x - kpg) / rhs_norm
        if not np.all(np.isfinite(x)) or res > 1e-9:
            x = None
    except RuntimeError:  # exactly singular: zero modes beyond the translations
        x = None
    if x is None:
        x = singular_solve(kpp, kpg)
    return float(mats.kgg - kpg @ x)


def singular_solve(kpp, kpg):
    """Minimum-norm solution of a consistent, singular symmetric system (floppy modes)."""
    m = kpp.shape[0]
    if m <= 4000:
        w, v = np.linalg.eigh(kpp.toarray())
        cut = 1e-10 * max(float(np.abs(w).max()), 1e-300)
        c = v.T @ kpg
        inv = np.where(np.abs(w) > cut, 1.0 / np.where(np.abs(w) > cut, w, 1.0), 0.0)
        return v @ (inv * c)
    x, _ = spla.minres(kpp, kpg, rtol=1e-14, maxiter=20 * m)
    return x


class PencilLU:
    """Sparse LU factorisations of ``A(omega) = K + i omega B`` on one fixed pattern.

    The first factorisation chooses a fill-reducing symmetric ordering (SuperLU's minimum
    degree on ``A^T + A``); every later frequency reuses it (``permc_spec="NATURAL"`` on the
    permuted matrix) with diagonal pivots, which is safe here: ``A`` is complex symmetric and
    ``v^H A v`` has a positive imaginary part (``B`` positive definite on the reduced dofs), so
    every leading minor is non-zero. A factorisation whose residual is not tiny is redone with
    threshold pivoting. Vectors (``kg``, ``bg``, ``k``, ``b``, solves) are in permuted order.
    """

    def __init__(self, kpp, kpg, bpp, bpg):
        self.m = kpp.shape[0]
        both = (kpp + 1j * bpp).tocsc()
        both.sort_indices()
        self._orig = both
        self._kpg, self._bpg = kpg, bpg
        self.order = None

    def _set_order(self, perm_c):
        order = np.argsort(perm_c)
        c = self._orig[order][:, order].tocsc()
        c.sort_indices()
        self.order = order
        self.indices, self.indptr, self.shape = c.indices, c.indptr, c.shape
        self.kdata, self.bdata = c.data.real.copy(), c.data.imag.copy()
        self.k = sp.csc_matrix((self.kdata, self.indices, self.indptr), self.shape)
        self.b = sp.csc_matrix((self.bdata, self.indices, self.indptr), self.shape)
        self.kg = self._kpg[order]
        self.bg = self._bpg[order]

    def matrix(self, w):
        return sp.csc_matrix(
            (self.kdata + 1j * w * self.bdata, self.indices, self.indptr), self.shape
        )

    def factor(self, w):
        """A solver for ``A(w)`` (object with ``.solve(v)``), vectors in permuted order."""
        opts = {"permc_spec": "NATURAL", "diag_pivot_thresh": 0.0,
                "options": {"SymmetricMode": True}}
        if self.order is None:
            a = sp.csc_matrix((self._orig.data.real + 1j * w * self._orig.data.imag,
                               self._orig.indices, self._orig.indptr), self._orig.shape)
            lu0 = spla.splu(a, **{**opts, "permc_spec": "MMD_AT_PLUS_A"})
            self._set_order(lu0.perm_c)
            lu = PermutedLU(lu0, self.order)
        else:
            a = self.matrix(w)
            lu = spla.splu(a, **opts)
        a = self.matrix(w)
        probe = self.kg + 1j * w * self.bg
        if np.any(probe):
            x = lu.solve(probe)
            res = np.linalg.norm(a @ x - probe) / np.linalg.norm(probe)
            if not np.isfinite(res) or res > 1e-10:
                lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=1.0)
        return lu


class PermutedLU:
    """A factorisation of the unpermuted matrix, used with permuted vectors."""

    def __init__(self, lu, order):
        self.lu, self.order, self.inverse = lu, order, np.argsort(order)

    def solve(self, v):
        return self.lu.solve(np.ascontiguousarray(v[self.inverse]))[self.order]
