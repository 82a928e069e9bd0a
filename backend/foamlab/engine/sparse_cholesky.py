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
def _postorder(parent, n):
    """A postorder of the forest ``parent`` (children in increasing order): ``post[k]`` is
    the k-th column visited. Reordering by it keeps the fill and makes every subtree's
    columns contiguous, so that a child supernode can end right before its parent."""
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for j in range(n - 1, -1, -1):
        p = parent[j]
        if p != -1:
            nxt[j] = head[p]
            head[p] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for root in range(n):
        if parent[root] != -1:
            continue
        top = 0
        stack[0] = root
        while top >= 0:
            j = stack[top]
            c = head[j]
            if c == -1:
                top -= 1
                post[k] = j
                k += 1
            else:
                head[j] = nxt[c]
                top += 1
                stack[top] = c
    return post


#: relaxed amalgamation (CHOLMOD's defaults): a supernode merged with its parent may hold up
#: to this fraction of explicit zeros, for merged widths up to 4, 16, 48 columns and beyond
_RELAX_COLS = (4, 16, 48)
_RELAX_ZEROS = (1.0, 0.8, 0.1, 0.05)


@njit(cache=True)
def _supernodes(parent, counts, n):
    """Supernodes of L: fundamental ones (column j + 1 continues j's when it is its parent
    and its structure is j's less j), then merged with their parent supernode where that
    starts right after them and the merged block's explicit zeros stay within
    ``_RELAX_ZEROS``. Returns the first column of each supernode, and n."""
    if n == 0:
        return np.zeros(1, np.int64)
    starts = np.empty(n + 1, np.int64)
    ns = 1
    starts[0] = 0
    for j in range(n - 1):
        if not (parent[j] == j + 1 and counts[j] == counts[j + 1] + 1):
            starts[ns] = j + 1
            ns += 1
    starts[ns] = n
    fund = starts[:ns + 1].copy()
    out = np.empty(ns + 1, np.int64)
    out[0] = 0
    k = 1
    gf = 0  # first column of the supernode being grown
    nnz = 0.0  # entries of L in its columns
    for s in range(ns):
        f, l = fund[s], fund[s + 1]
        for j in range(f, l):
            nnz += counts[j]
        if s + 1 == ns:
            break
        # merge with the next fundamental supernode if it is this one's parent
        lnext = fund[s + 2]
        merge = False
        p = parent[l - 1]
        if p >= l and p < lnext:
            width = lnext - gf
            rows = width + counts[lnext - 1] - 1
            total = width * (width + 1) / 2.0 + width * (rows - width)
            nnz_m = nnz
            for j in range(l, lnext):
                nnz_m += counts[j]
            frac = (total - nnz_m) / total
            if width <= _RELAX_COLS[0]:
                merge = frac <= _RELAX_ZEROS[0]
            elif width <= _RELAX_COLS[1]:
                merge = frac < _RELAX_ZEROS[1]
            elif width <= _RELAX_COLS[2]:
                merge = frac < _RELAX_ZEROS[2]
            else:
                merge = frac < _RELAX_ZEROS[3]
        if not merge:
            out[k] = l
            k += 1
            gf = l
            nnz = 0.0
    out[k] = n
    return out[:k + 1].copy()


@njit(cache=True)
def _add_rows(rows, p0, p1, l, s, mark, buf, k):
    """Append to ``buf[k:]`` the rows ``rows[p0:p1]`` from ``l`` on not yet marked for
    supernode ``s`` (and mark them); returns the new count."""
    for p in range(p0, p1):
        i = rows[p]
        if i >= l and mark[i] != s:
            mark[i] = s
            buf[k] = i
            k += 1
    return k


@njit(cache=True)
def _snode_structure(lp_a, li_a, starts, parent, counts, n):
    """Row structure of every supernode, sorted, its own columns first: the rows of its
    columns in A (lower CSC ``lp_a, li_a``) and of its children's structures, from its first
    column on. Returns ``(rp, ri, ok)``: supernode s has rows ``ri[rp[s]:rp[s + 1]]``."""
    nsup = starts.shape[0] - 1
    snode_of = np.empty(n, np.int64)
    for s in range(nsup):
        for j in range(starts[s], starts[s + 1]):
            snode_of[j] = s
    rp = np.zeros(nsup + 1, np.int64)
    for s in range(nsup):
        f, l = starts[s], starts[s + 1]
        rp[s + 1] = rp[s] + (l - f) + counts[l - 1] - 1
    ri = np.empty(rp[nsup], np.int64)
    head = np.full(nsup, -1, np.int64)  # children of each supernode
    nxt = np.full(nsup, -1, np.int64)
    for s in range(nsup - 1, -1, -1):
        p = parent[starts[s + 1] - 1]
        if p != -1:
            t = snode_of[p]
            nxt[s] = head[t]
            head[t] = s
    mark = np.full(n, -1, np.int64)
    buf = np.empty(n, np.int64)
    for s in range(nsup):
        f, l = starts[s], starts[s + 1]
        k = np.int64(0)
        for j in range(f, l):
            mark[j] = s
            buf[k] = j
            k += 1
        for j in range(f, l):
            k = _add_rows(li_a, lp_a[j], lp_a[j + 1], l, s, mark, buf, k)
        c = head[s]
        while c != -1:
            k = _add_rows(ri, rp[c], rp[c + 1], l, s, mark, buf, k)
            c = nxt[c]
        if k != rp[s + 1] - rp[s]:
            return rp, ri, False
        ri[rp[s]:rp[s + 1]] = np.sort(buf[:k])
    return rp, ri, True


#: a supernode's update of another is a BLAS product from this many multiply-adds (below,
#: plain loops); a block is factored in panels of this many columns
_BLAS_MIN = 2048
_PANEL = 8


@njit(cache=True)
def _factor(lp_a, li_a, lx_a, starts, rp, ri, px, lx):
    """Left-looking supernodal Cholesky of the lower CSC ``lp_a, li_a, lx_a`` into dense
    column-major blocks: supernode s is ``lx[px[s]:px[s + 1]]``, its rows ``ri[rp[s]:]`` by its
    columns. Returns the first column whose pivot is not positive, or -1."""
    n = lp_a.shape[0] - 1
    nsup = starts.shape[0] - 1
    snode_of = np.empty(n, np.int64)
    maxr = 1
    for s in range(nsup):
        for j in range(starts[s], starts[s + 1]):
            snode_of[j] = s
        maxr = max(maxr, rp[s + 1] - rp[s])
    rmap = np.empty(n, np.int64)
    head = np.full(nsup, -1, np.int64)  # the supernodes that update s next, linked
    link = np.full(nsup, -1, np.int64)
    nextp = np.zeros(nsup, np.int64)  # where in d's rows its next update starts
    w = np.empty(_BLAS_MIN)  # the loops' products: mr * mc < _BLAS_MIN
    rel = np.empty(maxr, np.int64)
    for s in range(nsup):
        f, l = starts[s], starts[s + 1]
        nc = l - f
        r0 = rp[s]
        nr = rp[s + 1] - r0
        base = px[s]
        for k in range(nr):
            rmap[ri[r0 + k]] = k
        lx[base:base + nr * nc] = 0.0
        for j in range(f, l):
            cb = base + (j - f) * nr
            for p in range(lp_a[j], lp_a[j + 1]):
                lx[cb + rmap[li_a[p]]] += lx_a[p]
        d = head[s]
        while d != -1:  # subtract L_d[p1:, :] L_d[p1:p2, :]^T for the rows p1:p2 in s
            dnext = link[d]
            q0 = rp[d]
            ndr = rp[d + 1] - q0
            ndc = starts[d + 1] - starts[d]
            dbase = px[d]
            p1 = nextp[d]
            p2 = p1
            while p2 < ndr and ri[q0 + p2] < l:
                p2 += 1
            mr = ndr - p1
            mc = p2 - p1
            for a in range(mr):  # where d's rows p1: sit in s's block
                rel[a] = rmap[ri[q0 + p1 + a]]
            if mr * mc * ndc >= _BLAS_MIN:
                blk = lx[dbase:dbase + ndr * ndc].reshape((ndc, ndr))
                xa = np.ascontiguousarray(blk[:, p1:])
                wm = np.dot(np.ascontiguousarray(xa[:, :mc].T), xa)
                for b in range(mc):
                    cb = base + rel[b] * nr
                    for a in range(b, mr):
                        lx[cb + rel[a]] -= wm[b, a]
            else:
                w[:mr * mc] = 0.0
                for k in range(ndc):
                    col = dbase + k * ndr + p1
                    for b in range(mc):
                        lbk = lx[col + b]
                        if lbk != 0.0:
                            wb = b * mr
                            for a in range(b, mr):
                                w[wb + a] += lx[col + a] * lbk
                for b in range(mc):
                    cb = base + rel[b] * nr
                    wb = b * mr
                    for a in range(b, mr):
                        lx[cb + rel[a]] -= w[wb + a]
            nextp[d] = p2
            if p2 < ndr:
                t = snode_of[ri[q0 + p2]]
                link[d] = head[t]
                head[t] = d
            d = dnext
        # the block itself, in panels: a panel is updated by the columns before it (one
        # product), then factored column by column
        pt = lx[base:base + nr * nc].reshape((nc, nr))
        for j0 in range(0, nc, _PANEL):
            j1 = min(nc, j0 + _PANEL)
            if j0 > 0:
                xa = np.ascontiguousarray(pt[:j0, j0:])
                wm = np.dot(np.ascontiguousarray(xa[:, :j1 - j0].T), xa)
                for b in range(j1 - j0):
                    for a in range(b, nr - j0):
                        pt[j0 + b, j0 + a] -= wm[b, a]
            for c in range(j0, j1):
                cc = base + c * nr
                for k in range(j0, c):
                    ck = base + k * nr
                    lck = lx[ck + c]
                    if lck != 0.0:
                        for a in range(c, nr):
                            lx[cc + a] -= lx[ck + a] * lck
                dg = lx[cc + c]
                if not dg > 0.0:
                    return f + c
                dg = np.sqrt(dg)
                lx[cc + c] = dg
                inv = 1.0 / dg
                for a in range(c + 1, nr):
                    lx[cc + a] *= inv
        nextp[s] = nc
        if nc < nr:
            t = snode_of[ri[r0 + nc]]
            link[s] = head[t]
            head[t] = s
    return -1


@njit(cache=True)
def _solve(starts, rp, ri, px, lx, order, b):
    """``A^-1 b`` from ``P A P^T = L L^T`` in supernodes (``order``: the permutation,
    ``y = b[order]``); each supernode gathers its rows of y, works on them densely and
    scatters them back."""
    n = order.shape[0]
    nsup = starts.shape[0] - 1
    y = np.empty(n)
    for k in range(n):
        y[k] = b[order[k]]
    maxr = 1
    for s in range(nsup):
        maxr = max(maxr, rp[s + 1] - rp[s])
    v = np.empty(maxr)
    for s in range(nsup):  # L y = b
        f, l = starts[s], starts[s + 1]
        r0 = rp[s]
        nr = rp[s + 1] - r0
        for a in range(nr):
            v[a] = y[ri[r0 + a]]
        for c in range(l - f):
            cc = px[s] + c * nr
            vc = v[c] / lx[cc + c]
            v[c] = vc
            for a in range(c + 1, nr):
                v[a] -= lx[cc + a] * vc
        for a in range(nr):
            y[ri[r0 + a]] = v[a]
    for s in range(nsup - 1, -1, -1):  # L^T x = y
        f, l = starts[s], starts[s + 1]
        r0 = rp[s]
        nr = rp[s + 1] - r0
        for a in range(nr):
            v[a] = y[ri[r0 + a]]
        for c in range(l - f - 1, -1, -1):
            cc = px[s] + c * nr
            acc = v[c]
            for a in range(c + 1, nr):
                acc -= lx[cc + a] * v[a]
            v[c] = acc / lx[cc + c]
        for c in range(l - f):
            y[f + c] = v[c]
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
        # pivots on the diagonal, so its column order is a symmetric ordering); the
        # incomplete factorisation that drops everything computes the same column order as
        # the complete one, at a fraction of its cost
        stand = full.copy()
        rows = np.repeat(np.arange(m), np.diff(full.indptr))
        stand.data = np.where(full.indices == rows, m + 1.0, -1.0 / max(m, 1))
        lu = spla.spilu(stand, drop_tol=1.0, fill_factor=1.0, permc_spec="MMD_AT_PLUS_A",
                        diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        order = np.argsort(lu.perm_c).astype(np.int64)  # new index k holds old order[k]
        # postorder the elimination tree (same fill; subtrees contiguous, so supernodes can
        # be merged with their parents)
        cp, ci, _ = self._upper(full, order)
        order = order[_postorder(_etree(cp, ci, m), m)]
        self.order = order
        cp, ci, perm = self._upper(full, order)
        parent = _etree(cp, ci, m)
        counts = _column_counts(cp, ci, parent, m)
        self._nnz = int(counts.sum())
        low = sp.tril(perm).tocsc()
        low.sort_indices()
        self._lp = low.indptr.astype(np.int64)
        self._li = low.indices.astype(np.int64)
        self._src = low.data.astype(np.int64) - 1  # upper-CSR position of each entry
        self._starts = _supernodes(parent, counts, m)
        self._rp, self._ri, ok = _snode_structure(self._lp, self._li, self._starts, parent,
                                                  counts, m)
        if not ok:  # cannot happen for a consistent symbolic analysis
            raise RuntimeError("CholeskyPattern: supernode structure does not match counts")
        sizes = np.diff(self._rp) * np.diff(self._starts)
        self._px = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._lx = np.empty(int(self._px[-1]))
        self._ok = False

    @staticmethod
    def _upper(full, order):
        perm = full[order][:, order]
        upper = sp.triu(perm).tocsc()
        upper.sort_indices()
        return upper.indptr.astype(np.int64), upper.indices.astype(np.int64), perm

    @property
    def factor_nnz(self) -> int:
        """Entries of L (its structural nonzeros; the supernodes' blocks hold a few more)."""
        return self._nnz

    def factor(self, data) -> bool:
        cx = np.ascontiguousarray(np.asarray(data, np.float64)[self._src])
        self._ok = _factor(self._lp, self._li, cx, self._starts, self._rp, self._ri,
                           self._px, self._lx) < 0
        return self._ok

    def solve(self, rhs):
        if not self._ok:
            raise RuntimeError("CholeskyPattern.solve: no positive definite factor")
        return _solve(self._starts, self._rp, self._ri, self._px, self._lx, self.order,
                      np.ascontiguousarray(rhs, dtype=np.float64))

    def close(self):
        pass
