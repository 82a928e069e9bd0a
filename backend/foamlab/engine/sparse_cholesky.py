"""Sparse Cholesky factorisation of symmetric matrices on one fixed pattern (numba).

The quasistatic integrator factors many Hessians ``H + shift I`` of a 2D/3D contact network
on one pattern (the pair list's): a minimum-degree ordering and the symbolic analysis
(elimination tree, the pattern of the factor) are computed once per pattern
(:class:`CholeskyPattern`), and each matrix then costs one numerical factorisation, an
up-looking sparse Cholesky ``P A P^T = L L^T`` (T. Davis, *Direct Methods for Sparse Linear
Systems*, SIAM 2006, ch. 4). A pivot that is not positive means the matrix is not positive
definite (the factorisation stops there). Deterministic: the result depends on the pattern
and the values only.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit


@njit(cache=True)
def _etree(cp, ci, n):
    """Elimination tree of the symmetric matrix whose upper triangle is the CSC ``cp, ci``."""
    parent = np.full(n, -1, np.int64)
    ancestor = np.full(n, -1, np.int64)
    for k in range(n):
        for p in range(cp[k], cp[k + 1]):
            i = ci[p]
            while i != -1 and i < k:
                inext = ancestor[i]
                ancestor[i] = k
                if inext == -1:
                    parent[i] = k
                i = inext
    return parent


@njit(cache=True)
def _ereach(cp, ci, k, parent, s, w):
    """The pattern of row ``k`` of L (columns < k), topologically ordered in ``s[top:]``."""
    n = parent.shape[0]
    top = n
    w[k] = k
    for p in range(cp[k], cp[k + 1]):
        i = ci[p]
        if i > k:
            continue
        length = 0
        while w[i] != k:
            s[length] = i
            length += 1
            w[i] = k
            i = parent[i]
        while length > 0:
            top -= 1
            length -= 1
            s[top] = s[length]
    return top


@njit(cache=True)
def _column_counts(cp, ci, parent, n):
    """Entries per column of L (the diagonal included)."""
    counts = np.ones(n, np.int64)
    s = np.empty(n, np.int64)
    w = np.full(n, -1, np.int64)
    for k in range(n):
        top = _ereach(cp, ci, k, parent, s, w)
        for t in range(top, n):
            counts[s[t]] += 1
    return counts


@njit(cache=True)
def _factor(cp, ci, cx, parent, lp, li, lx):
    """Up-looking Cholesky into ``(lp, li, lx)`` (CSC, diagonal first in each column);
    returns the first column whose pivot is not positive, or -1 if positive definite."""
    n = parent.shape[0]
    s = np.empty(n, np.int64)
    w = np.full(n, -1, np.int64)
    x = np.zeros(n)
    c = lp[:n].copy()
    for k in range(n):
        top = _ereach(cp, ci, k, parent, s, w)
        x[k] = 0.0
        for p in range(cp[k], cp[k + 1]):
            if ci[p] <= k:
                x[ci[p]] += cx[p]
        d = x[k]
        x[k] = 0.0
        for t in range(top, n):
            i = s[t]
            lki = x[i] / lx[lp[i]]
            x[i] = 0.0
            for p in range(lp[i] + 1, c[i]):
                x[li[p]] -= lx[p] * lki
            d -= lki * lki
            p = c[i]
            c[i] += 1
            li[p] = k
            lx[p] = lki
        if not d > 0.0:
            return k
        p = c[k]
        c[k] += 1
        li[p] = k
        lx[p] = np.sqrt(d)
    return -1


@njit(cache=True)
def _solve(lp, li, lx, order, b):
    """``A^-1 b`` from ``P A P^T = L L^T`` (``order``: the permutation, ``y = b[order]``)."""
    n = order.shape[0]
    y = np.empty(n)
    for k in range(n):
        y[k] = b[order[k]]
    for j in range(n):  # L y = b
        y[j] /= lx[lp[j]]
        for p in range(lp[j] + 1, lp[j + 1]):
            y[li[p]] -= lx[p] * y[j]
    for j in range(n - 1, -1, -1):  # L^T x = y
        for p in range(lp[j] + 1, lp[j + 1]):
            y[j] -= lx[p] * y[li[p]]
        y[j] /= lx[lp[j]]
    out = np.empty(n)
    for k in range(n):
        out[order[k]] = y[k]
    return out


class CholeskyPattern:
    """The ordering and symbolic analysis of one pattern, given as the upper triangle in CSR
    (``indptr``, ``indices``, every diagonal entry stored); :meth:`factor` factors values in
    that order (True if positive definite), :meth:`solve` solves with the last factor that
    succeeded."""

    def __init__(self, indptr, indices, m: int):
        m = int(m)
        self.m = m
        indptr = np.asarray(indptr, np.int64)
        indices = np.asarray(indices, np.int64)
        nnz = indices.shape[0]
        up = sp.csr_matrix((np.arange(1.0, nnz + 1.0), indices, indptr), shape=(m, m))
        low = up.T.tocsr()
        low.setdiag(0.0)
        full = (up + low).tocsc()
        full.sort_indices()
        # minimum degree on the pattern alone (a diagonally dominant stand-in keeps SuperLU's
        # pivots on the diagonal, so its column order is a symmetric ordering)
        stand = full.copy()
        rows = np.repeat(np.arange(m), np.diff(full.indptr))
        stand.data = np.where(full.indices == rows, m + 1.0, -1.0 / max(m, 1))
        lu = spla.splu(stand, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
        order = np.argsort(lu.perm_c).astype(np.int64)  # new index k holds old order[k]
        self.order = order
        perm = full[order][:, order]
        upper = sp.triu(perm).tocsc()
        upper.sort_indices()
        self._cp = upper.indptr.astype(np.int64)
        self._ci = upper.indices.astype(np.int64)
        self._src = upper.data.astype(np.int64) - 1  # upper-CSR position of each entry
        self._parent = _etree(self._cp, self._ci, m)
        counts = _column_counts(self._cp, self._ci, self._parent, m)
        self._lp = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._li = np.empty(int(self._lp[-1]), np.int64)
        self._lx = np.empty(int(self._lp[-1]))
        self._ok = False

    @property
    def factor_nnz(self) -> int:
        return int(self._lp[-1])

    def factor(self, data) -> bool:
        cx = np.ascontiguousarray(np.asarray(data, np.float64)[self._src])
        self._ok = _factor(self._cp, self._ci, cx, self._parent, self._lp, self._li,
                           self._lx) < 0
        return self._ok

    def solve(self, rhs):
        if not self._ok:
            raise RuntimeError("CholeskyPattern.solve: no positive definite factor")
        return _solve(self._lp, self._li, self._lx, self.order,
                      np.ascontiguousarray(rhs, dtype=np.float64))

    def close(self):
        pass
