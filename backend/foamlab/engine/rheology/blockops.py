"""Memory-bound kernels of the real-pole Krylov solver (:mod:`.realkrylov`): the fused sparse
products ``K q``, ``B q`` on the shared pattern and the tall-skinny dots and updates against the
stored basis columns, each one pass over the data.

Shapes: ``m`` dofs; stored columns ``[m, cap]`` Fortran-ordered (each column contiguous), of
which the first ``e`` are used; a block of ``p`` columns ``[m, p]`` Fortran-ordered; CSR pattern
``indptr [m + 1]``, ``indices [nnz]`` with the values of ``K`` and ``B`` on it (``[nnz]`` each).

Why (measured on a 2D packing, m = 2·10^5, 41 stored columns, serial OpenBLAS, 2-core Xeon):
``W^T X`` for a two-column ``X`` took 14.7 ms in OpenBLAS's ``gemm`` (4.4 GB/s, one pass),
``W @ h`` 5.9 ms (11 GB/s); scipy's ``K @ q`` and ``B @ q`` 13.8 ms each for two columns. The
kernels below go over the rows in blocks of :data:`ROW_BLOCK`, so that a block of the basis
and of ``X`` stays in cache while every dot is accumulated (one pass over ``W`` at the rate of
``W @ h``), and read the pattern once for both products. Summation order differs from BLAS
(last bits only); it is fixed, so a run is reproducible on one machine.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Rows per block: a block of 80 basis columns (160 kB) stays in a core's L2 cache between the
#: update and the dots of :func:`subtract_then_dots`.
ROW_BLOCK = 256


@njit(cache=True)
def pattern_products(indptr, indices, kdata, bdata, w, kw, bw, k0, n):
    """``kw[:, k0:k0+n] = K w[:, k0:k0+n]`` and ``bw[:, k0:k0+n] = B w[:, k0:k0+n]`` with ``K``,
    ``B`` on one CSR pattern (one pass over ``indptr``, ``indices``)."""
    m = len(indptr) - 1
    for c in range(k0, k0 + n):
        for i in range(m):
            sk = 0.0
            sb = 0.0
            for jj in range(indptr[i], indptr[i + 1]):
                v = w[indices[jj], c]
                sk += kdata[jj] * v
                sb += bdata[jj] * v
            kw[i, c] = sk
            bw[i, c] = sb


@njit(cache=True)
def pattern_products2(indptr, indices, kdata, bdata, w, kw, bw, k0):
    """:func:`pattern_products` for a block of exactly two columns, both in the same pass."""
    m = len(indptr) - 1
    c0 = k0
    c1 = k0 + 1
    for i in range(m):
        sk0 = 0.0
        sb0 = 0.0
        sk1 = 0.0
        sb1 = 0.0
        for jj in range(indptr[i], indptr[i + 1]):
            j = indices[jj]
            kv = kdata[jj]
            bv = bdata[jj]
            v0 = w[j, c0]
            v1 = w[j, c1]
            sk0 += kv * v0
            sb0 += bv * v0
            sk1 += kv * v1
            sb1 += bv * v1
        kw[i, c0] = sk0
        bw[i, c0] = sb0
        kw[i, c1] = sk1
        bw[i, c1] = sb1


@njit(cache=True, fastmath=True)
def _dot(a, x):
    s = 0.0
    for r in range(len(a)):
        s += a[r] * x[r]
    return s


@njit(cache=True)
def dots(a, e, x, out):
    """``out[:e, :] = a[:, :e]^T x`` (``x [m, p]``, ``out [>= e, p]``), one pass over ``a``."""
    m = a.shape[0]
    p = x.shape[1]
    out[:e, :] = 0.0
    for r0 in range(0, m, ROW_BLOCK):
        r1 = min(m, r0 + ROW_BLOCK)
        for j in range(e):
            for c in range(p):
                out[j, c] += _dot(a[r0:r1, j], x[r0:r1, c])


@njit(cache=True, fastmath=True)
def _dots_2x3(a, b, x0, x1, x2):
    """The six dots of ``a``, ``b`` with ``x0``, ``x1``, ``x2`` (equal lengths), one pass."""
    s0 = s1 = s2 = t0 = t1 = t2 = 0.0
    for r in range(len(a)):
        u = a[r]
        v = b[r]
        y0 = x0[r]
        y1 = x1[r]
        y2 = x2[r]
        s0 += u * y0
        s1 += u * y1
        s2 += u * y2
        t0 += v * y0
        t1 += v * y1
        t2 += v * y2
    return s0, s1, s2, t0, t1, t2


@njit(cache=True)
def new_column_dots(w, kw, bw, g, k0, e, out_k, out_b, out_g):
    """The dots a new block (columns ``k0:e``) adds, in one pass over the rows of ``w``:
    ``out_k[j, i] = w[:, j] . kw[:, k0 + i]`` (``= (W^T K W)[j, k0 + i]``), ``out_b`` likewise
    with ``bw``, for ``j < e``; and ``out_g[t n + i, l] = x_t[:, k0 + i] . g[:, l]`` for
    ``x_0 = w``, ``x_1 = kw``, ``x_2 = bw``, ``n = e - k0``, ``g [m, 2]``."""
    m = w.shape[0]
    n = e - k0
    out_k[:e, :] = 0.0
    out_b[:e, :] = 0.0
    out_g[:, :] = 0.0
    for r0 in range(0, m, ROW_BLOCK):
        r1 = min(m, r0 + ROW_BLOCK)
        for i in range(n):
            c = k0 + i
            kc = kw[r0:r1, c]
            bc = bw[r0:r1, c]
            for j in range(0, e, 3):
                j1 = min(j + 1, e - 1)
                j2 = min(j + 2, e - 1)
                s0, s1, s2, t0, t1, t2 = _dots_2x3(kc, bc, w[r0:r1, j], w[r0:r1, j1],
                                                   w[r0:r1, j2])
                out_k[j, i] += s0
                out_b[j, i] += t0
                if j + 1 < e:
                    out_k[j + 1, i] += s1
                    out_b[j + 1, i] += t1
                if j + 2 < e:
                    out_k[j + 2, i] += s2
                    out_b[j + 2, i] += t2
            s0, s1, s2, t0, t1, t2 = _dots_2x3(g[r0:r1, 0], g[r0:r1, 1], w[r0:r1, c], kc, bc)
            out_g[i, 0] += s0
            out_g[n + i, 0] += s1
            out_g[2 * n + i, 0] += s2
            out_g[i, 1] += t0
            out_g[n + i, 1] += t1
            out_g[2 * n + i, 1] += t2


@njit(cache=True, fastmath=True)
def _axpy(x, a, h):
    for r in range(len(x)):
        x[r] -= h * a[r]


@njit(cache=True)
def subtract(a, e, h, x):
    """``x -= a[:, :e] @ h[:e]`` in place (``x [m, p]``)."""
    m = a.shape[0]
    p = x.shape[1]
    for r0 in range(0, m, ROW_BLOCK):
        r1 = min(m, r0 + ROW_BLOCK)
        for c in range(p):
            for j in range(e):
                _axpy(x[r0:r1, c], a[r0:r1, j], h[j, c])


@njit(cache=True)
def subtract_then_dots(a, e, h, x, out, norm2):
    """``x -= a[:, :e] @ h[:e]`` in place, then ``out[:e] = a[:, :e]^T x`` and ``norm2[c] =
    |x[:, c]|^2`` of the updated ``x``, block by block of rows (one pass over ``a``): the first
    projection of classical Gram–Schmidt and the dots of its second one."""
    m = a.shape[0]
    p = x.shape[1]
    out[:e, :] = 0.0
    norm2[:] = 0.0
    for r0 in range(0, m, ROW_BLOCK):
        r1 = min(m, r0 + ROW_BLOCK)
        for c in range(p):
            for j in range(e):
                _axpy(x[r0:r1, c], a[r0:r1, j], h[j, c])
            norm2[c] += _dot(x[r0:r1, c], x[r0:r1, c])
        for j in range(e):
            for c in range(p):
                out[j, c] += _dot(a[r0:r1, j], x[r0:r1, c])


def column_norms(x: np.ndarray) -> np.ndarray:
    """``|x[:, c]|`` for a Fortran-ordered ``x [m, p]``."""
    return np.sqrt(np.einsum("ij,ij->j", x, x))
