"""Real-pole rational Krylov solver for ``V G*(omega)`` on a frequency grid (docs/model.md §4,
docs/rheology.md "Solvers").

The particle response ``x(omega) = A(omega)^-1 a(omega)``, ``A = K + i omega B``,
``a = K_pg + i omega B_pg``, is sought by Galerkin projection on a real orthonormal basis ``W``
of a rational Krylov space with *real* poles ``sigma_j >= 0``:
``span{(C_j^-1 B)^k C_j^-1 [K_pg, B_pg], k < depth}``, ``C_j = K + sigma_j B``. ``C_j`` is
real symmetric (positive definite at a relaxed state for ``sigma > 0``), so each pole costs one
real LDL^T (or LU) factorisation (:mod:`.direct`), about a third of a complex one, and all its
vectors are real. The projected pencil ``(W^T K W, W^T B W)`` is diagonalised once, which gives
every frequency at O(k) cost. Because ``A`` is complex symmetric and ``W`` real, the error of
``s = a^T x`` is ``r^T A^-1 r`` (quadratic in the residual ``r``).

Error control (all on the given grid): the true residual ``r(omega) = a - A W y`` and its
normwise backward error ``eta = |r| / ((|K| + omega |B|) |x| + |a|)`` at every frequency, and
the change of ``V G*`` between the last two checkpoints (every :data:`CHECK_EVERY` block steps
within a pole, and between poles). Converged when ``eta < eta_tol`` *and* the change is below
``tol`` (relative to ``|V G*|``) at every frequency. Otherwise the next pole goes to the
worst frequency (``sigma = omega_worst``); after ``max_poles`` the frequencies still
uncertified are solved by one complex LU each (:class:`.pencil.PencilLU`), so the result stays
exact at bounded cost. Ruhe, Linear Algebra Appl. 58, 391 (1984),
doi:10.1016/0024-3795(84)90221-0; Tighe, PRL 107, 158303 (2011).

Everything depends only on the problem (fixed depth, fixed checkpoints, deterministic
factorisations), so two runs give the same spectrum to the bit.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import blockops
from .direct import RESIDUAL_TOL, SymmetricPencil, symmetric_backend
from .matrices import ResponseMatrices
from .pencil import PencilLU, reduced_blocks, remember_static, static_schur

#: Block Arnoldi steps per pole (two vectors each: from K_pg and B_pg). Measured on 3D
#: N = 3000 packings (relaxed and jittered lattice, 60 frequencies 1e-5..10): depths 16-20
#: were the fastest (one real factorisation costs about as much as 12 block steps); every
#: depth from 12 to 32 agreed with the complex-pole solver to < 1e-12.
DEPTH = 20
#: Checkpoints (projected solve and change test) every this many block steps; the change is
#: measured against each of the last :data:`CHANGE_SPAN` checkpoints (so over at least
#: ``CHECK_EVERY * CHANGE_SPAN`` block steps within a pole). A checkpoint costs O(k^3 + k^2 n_omega)
#: (the projected pencil), negligible next to a block step at the sizes where Krylov is used.
CHECK_EVERY = 2
CHANGE_SPAN = 2
#: A second Gram–Schmidt pass is made for a block whose components left in the basis's span
#: after the first exceed this fraction of its norm. Measured on relaxed packings: every block
#: lost a factor 2.5-10 of its norm in the first pass (so the former "lost half its norm" rule
#: always repeated it), yet what was left in the span was 3e-16-2e-15 of its norm in 3D
#: N = 3000 (no second pass needed); in 2D N = 10^4 it grows step by step without second
#: passes (4e-15 to 1.5e-12 over 16 steps), so there they resume once it crosses 1e-12. The
#: projected pencil uses the computed ``W^T K W``, ``W^T B W``, so the Galerkin solution
#: depends on the span of ``W``; orthogonality to 1e-12 leaves it well conditioned.
REORTH_TOL = 1e-12
#: The stored columns are first allocated for this many poles of :data:`DEPTH` two-column
#: steps (the relaxed packings measured need 2-3); beyond, they grow (a copy).
INITIAL_POLES = 3

def shared_pattern(kmat, bmat):
    """``(indptr, indices, kdata, bdata)``: ``K`` and ``B`` (CSR, symmetric) on their union
    pattern, for the fused products of :func:`.blockops.pattern_products2`."""
    kmat, bmat = sp.csr_matrix(kmat), sp.csr_matrix(bmat)
    if not (kmat.has_canonical_format and bmat.has_canonical_format
            and np.array_equal(kmat.indptr, bmat.indptr)
            and np.array_equal(kmat.indices, bmat.indices)):
        both = (kmat.astype(np.complex128) + 1j * bmat).tocsr()
        both.sum_duplicates()
        kmat = sp.csr_matrix((both.data.real.copy(), both.indices, both.indptr), both.shape)
        bmat = sp.csr_matrix((both.data.imag.copy(), both.indices, both.indptr), both.shape)
    return (kmat.indptr, kmat.indices,
            np.ascontiguousarray(kmat.data, dtype=np.float64),
            np.ascontiguousarray(bmat.data, dtype=np.float64))


class _Projection:
    """The growing orthonormal basis ``W`` [m, k] and its projections, updated per block.

    Keeps ``W``, ``K W``, ``B W`` (Fortran-ordered, allocated for :data:`INITIAL_POLES`
    poles' worth of columns: no copy while they suffice), the projected pencil ``W^T K W``,
    ``W^T B W``, the strain dots, and the Gram matrices of ``[K W, B W]`` (so the residual norm
    at every frequency costs O(k^2), not O(k m)). A block costs one fused sparse product and
    one pass over ``W`` (:mod:`.blockops`); the Gram matrices are brought up to date only
    when a backward error is asked (dense products, at BLAS's compute rate).
    """

    def __init__(self, kmat, bmat, kg, bg, w):
        self.kmat, self.bmat, self.kg, self.bg, self.w = kmat, bmat, kg, bg, w
        self.m = kmat.shape[0]
        self._pattern = shared_pattern(kmat, bmat)
        self.size = 0
        self.cap = 0
        self._gram_size = 0  # basis size the Gram matrices of [KW, BW] are up to
        self._cols = [np.zeros((self.m, 0), order="F") for _ in range(3)]  # W, KW, BW
        # [cap, cap]: W^T K W, W^T B W, (KW)^T KW, (KW)^T BW, (BW)^T BW
        self._sq = [np.zeros((0, 0)) for _ in range(5)]
        # [cap]: W^T kg, W^T bg, (KW)^T kg, (KW)^T bg, (BW)^T kg, (BW)^T bg
        self._vec = [np.zeros(0) for _ in range(6)]
        self._g = np.asfortranarray(np.stack([kg, bg], axis=1))
        self.a_norm2 = np.dot(kg, kg) + w**2 * np.dot(bg, bg)
        self.a_norm = np.sqrt(self.a_norm2)
        self.k_norm = float(spla.norm(kmat, 1))
        self.b_norm = float(spla.norm(bmat, 1))

    @property
    def basis(self):
        return self._cols[0][:, : self.size]

    def _grow(self, need):
        cap = min(self.m, max(2 * self.cap, need, 2 * DEPTH * INITIAL_POLES))
        k = self.size
        for i, old in enumerate(self._cols):
            grown = np.zeros((self.m, cap), order="F")  # (pages are touched as filled)
            grown[:, :k] = old[:, :k]
            self._cols[i] = grown
        for i, old in enumerate(self._sq):
            grown = np.zeros((cap, cap))
            grown[:k, :k] = old[:k, :k]
            self._sq[i] = grown
        for i, old in enumerate(self._vec):
            grown = np.zeros(cap)
            grown[:k] = old[:k]
            self._vec[i] = grown
        self.cap = cap

    def orthonormalise(self, new):
        """Columns of ``new`` [m, n] orthonormalised against the basis and each other.

        Classical Gram–Schmidt; the dots ``W^T v`` of the projected block come with the
        update (one pass over ``W``), and the projection is repeated ("twice is enough") only
        where they exceed :data:`REORTH_TOL` of the column's norm. Then a QR of the block;
        columns that fall below 1e-10 of their original norm (already in the span) are
        dropped (and the rest re-projected).
        """
        k = self.size
        basis = self._cols[0]
        v = np.array(new, dtype=np.float64, order="F", copy=True)
        norm0 = blockops.column_norms(v)
        if k:
            h = np.empty((k, v.shape[1]))
            h2 = np.empty((k, v.shape[1]))
            norm2 = np.empty(v.shape[1])
            blockops.dots(basis, k, v, h)
            blockops.subtract_then_dots(basis, k, h, v, h2, norm2)
            if np.any(np.abs(h2).max(axis=0) > REORTH_TOL * np.sqrt(norm2)):
                blockops.subtract(basis, k, h2, v)
        q, r = np.linalg.qr(v)
        keep = np.abs(np.diag(r)) > 1e-10 * max(float(norm0.max()), 1e-300)
        if not keep.all():
            q = np.asfortranarray(q[:, keep])
            if q.shape[1] and k:
                h = np.empty((k, q.shape[1]))
                blockops.dots(basis, k, q, h)
                blockops.subtract(basis, k, h, q)
                q, _ = np.linalg.qr(q)
        return q

    def add(self, q):
        """Append the orthonormal columns ``q``; returns ``B q`` (the next block's input)."""
        k, n = self.size, q.shape[1]
        if k + n > self.cap:
            self._grow(k + n)
        wm, kwm, bwm = self._cols
        e = k + n
        wm[:, k:e] = q
        indptr, indices, kdata, bdata = self._pattern
        if n == 2:
            blockops.pattern_products2(indptr, indices, kdata, bdata, wm, kwm, bwm, k)
        else:
            blockops.pattern_products(indptr, indices, kdata, bdata, wm, kwm, bwm, k, n)
        # one pass over W: K and B are symmetric, so the new rows of W^T K W, W^T B W are
        # W^T (K q), W^T (B q); the Gram matrices of [KW, BW] wait for backward_error
        pk = np.empty((e, n))  # W^T K q
        pb = np.empty((e, n))  # W^T B q
        dots = np.empty((3 * n, 2))  # [q, Kq, Bq]^T [kg, bg]
        blockops.new_column_dots(wm, kwm, bwm, self._g, k, e, pk, pb, dots)
        kr, br = self._sq[0], self._sq[1]
        for mat, col in ((kr, pk), (br, pb)):  # symmetric
            mat[:e, k:e] = col
            mat[k:e, :e] = col.T
        # W^T kg, W^T bg, (KW)^T kg, (KW)^T bg, (BW)^T kg, (BW)^T bg
        for i, (part, col) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1))):
            self._vec[i][k:e] = dots[part * n:(part + 1) * n, col]
        self.size = e
        return bwm[:, k:e]

    def solve(self):
        """``(s [k], coef, z, lam)``: ``s = a^T x`` from the projected pencil at every frequency;
        ``coef [k, size]`` the solutions in the eigenvector basis ``z`` of the pencil."""
        e = self.size
        kr = self._sq[0][:e, :e]
        br = self._sq[1][:e, :e]
        lam, z = scipy.linalg.eigh(0.5 * (kr + kr.T), 0.5 * (br + br.T), check_finite=False)
        c = z.T @ self._vec[0][:e]
        d = z.T @ self._vec[1][:e]
        iw = 1j * self.w[:, None]
        num = c[None, :] + iw * d[None, :]
        coef = num / (lam[None, :] + iw)
        return (num * coef).sum(axis=1), coef, z

    def _update_gram(self):
        """Bring the Gram matrices of ``[K W, B W]`` up to the current basis (the columns
        added since the last call; dense products, so BLAS runs at its compute rate)."""
        g0, e = self._gram_size, self.size
        if g0 == e:
            return
        _, kwm, bwm = self._cols
        _, _, gkk, gkb, gbb = self._sq
        kw, bw = kwm[:, :e], bwm[:, :e]
        knew, bnew = kwm[:, g0:e], bwm[:, g0:e]
        for mat, left, right in ((gkk, kw, knew), (gbb, bw, bnew)):  # symmetric
            col = left.T @ right
            mat[:e, g0:e] = col
            mat[g0:e, :e] = col.T
        gkb[:e, g0:e] = kw.T @ bnew  # (KW)^T BW, new columns
        gkb[g0:e, :g0] = (bw[:, :g0].T @ knew).T  # new rows
        self._gram_size = e

    def backward_error(self, coef, z):
        """``eta [k]``: normwise backward error ``|r| / ((|K| + w |B|) |x| + |a|)`` of the
        projected solution, ``r = a - (K + i w B) W y``, from the Gram matrices:
        ``|r|^2 = |a|^2 - 2 Re(a^H A W y) + y^H (A W)^H (A W) y`` (accurate while
        ``|r| / |a|`` is above ~1e-8; the acceptance threshold is far above that)."""
        self._update_gram()
        e = self.size
        _, _, gkk, gkb, gbb = (m[:e, :e] for m in self._sq)
        _, _, kwkg, kwbg, bwkg, bwbg = (v[:e] for v in self._vec)
        w = self.w[:, None]
        zkk, zbb, zkb = z.T @ gkk @ z, z.T @ gbb @ z, z.T @ gkb @ z
        # a^H (A W z) = (kg - i w bg)^T (KW + i w BW) z
        p = (z.T @ kwkg)[None, :] + w**2 * (z.T @ bwbg)[None, :] + 1j * w * (
            (z.T @ bwkg)[None, :] - (z.T @ kwbg)[None, :])
        cross = np.real((p * coef).sum(axis=1))
        # y^H M y, M = Zkk + w^2 Zbb + i w (Zkb - Zkb^T) (Hermitian)
        quad = (np.real(np.einsum("fi,ij,fj->f", coef.conj(), zkk, coef))
                + self.w**2 * np.real(np.einsum("fi,ij,fj->f", coef.conj(), zbb, coef))
                + np.real(1j * self.w * np.einsum("fi,ij,fj->f", coef.conj(), zkb - zkb.T,
                                                  coef)))
        res2 = np.maximum(self.a_norm2 - 2.0 * cross + quad, 0.0)
        x_norm = np.linalg.norm(coef @ z.T, axis=1)
        return np.sqrt(res2) / ((self.k_norm + self.w * self.b_norm) * x_norm + self.a_norm)


def schur_real_krylov(
    mats: ResponseMatrices,
    omega: np.ndarray,
    tol: float = 1e-11,
    eta_tol: float = 1e-6,
    max_poles: int | None = None,
    backend: str | None = None,
    info: dict | None = None,
) -> np.ndarray:
    """``V G*(omega)`` by the real-pole rational Krylov projection (module doc).

    ``omega [k] >= 0``; returns ``V G*`` ``[k]`` complex. ``backend``: the factorisation backend
    (:func:`.direct.symmetric_backend`). ``info``, if given, is filled with ``backend``,
    ``poles`` (list of sigma), ``basis_size``, ``direct_solves`` (frequencies solved by complex
    LU because the projection did not certify them), ``max_eta`` and ``trace`` (per pole:
    sigma, basis size, largest eta, largest change).
    """
    contact = mats.damping == "contact"
    # dofs in a local order for the products; with PARDISO only (METIS orders the factor
    # itself): SuperLU's minimum degree on the reordered matrix factored 2x slower at 2e5
    # dofs (same fill), which costs more than the products gain
    backend = symmetric_backend(backend)
    kpp, kpg, bpp, bpg = reduced_blocks(mats, remove_translation=contact,
                                        local_order=backend == "pardiso")
    m = kpp.shape[0]
    info = {} if info is None else info
    info.update(method="krylov", backend=None, poles=[], basis_size=0, direct_solves=0,
                max_eta=0.0, trace=[])
    if m == 0 or not (np.any(kpg) or np.any(bpg)):
        return mats.kgg + 1j * omega * mats.bgg
    pos = omega > 0
    w = omega[pos]
    out = np.empty(len(omega), dtype=np.complex128)
    pencil = SymmetricPencil(kpp, bpp, backend=backend)
    info["backend"] = pencil.backend
    try:
        vg_static = None
        if contact:  # a sigma = 0 pole: K_pp with translations fixed (G0, low-omega moments)
            queue = [0.0]
        else:
            queue = []
        if len(w) and not contact:
            queue.append(float(w.min()))
        starts = np.stack([kpg, bpg], axis=1) if np.any(bpg) else kpg[:, None]
        proj = _Projection(pencil.k, pencil.b, kpg, bpg, w)
        budget = max_poles if max_poles is not None else max(6, len(w) // 5)
        s = np.zeros(len(w), dtype=np.complex128)
        eta = np.full(len(w), np.inf)
        change = np.full(len(w), np.inf)
        used = []
        evaluated = 0  # basis size at the last evaluation of s

        history = []  # s at the last CHANGE_SPAN checkpoints

        def evaluate():
            nonlocal s, change, eta, evaluated
            s_new, coef, z = proj.solve()
            scale = np.maximum(np.abs(mats.kgg + 1j * w * mats.bgg - s_new), 1e-300)
            change = np.full(len(w), np.inf)
            if len(history) == CHANGE_SPAN:
                change = np.max([np.abs(s_new - old) for old in history], axis=0) / scale
            history.append(s_new)
            del history[:-CHANGE_SPAN]
            s = s_new
            evaluated = proj.size
            return coef, z

        while queue:
            sigma = queue.pop(0)
            used.append(sigma)
            fac = pencil.factor(sigma)
            block = fac.solve(starts).reshape(m, -1)
            if pencil.residual(sigma, starts, block) > RESIDUAL_TOL and sigma == 0.0:
                # K_pp singular (floppy modes) or too ill-conditioned: no zero pole
                if not queue and len(w):
                    queue.append(float(w.min()))
                continue
            if sigma == 0.0:
                vg_static = float(mats.kgg - kpg @ block[:, 0])
            # (an inaccurate factorisation at sigma > 0 still spans a valid subspace: the
            # residual test below decides what it is worth)
            for step in range(DEPTH):
                q = proj.orthonormalise(block)
                if q.shape[1] == 0:
                    break
                bq = proj.add(q)
                if proj.size >= m:
                    break
                if len(w) and (step + 1) % CHECK_EVERY == 0:
                    coef, z = evaluate()
                    if change.max() < tol:
                        eta = proj.backward_error(coef, z)
                        if eta.max() < eta_tol:
                            break
                if step < DEPTH - 1:
                    block = fac.solve(bq).reshape(m, -1)
            if not len(w):
                break
            if proj.size != evaluated:
                coef, z = evaluate()
                eta = proj.backward_error(coef, z)
            elif not np.isfinite(eta).all() or change.max() >= tol:
                eta = proj.backward_error(coef, z)
            converged = eta.max() < eta_tol and change.max() < tol
            info["trace"].append((float(sigma), int(proj.size), float(eta.max()),
                                  float(change.max())))
            if converged or proj.size >= m or len(used) >= budget:
                break
            if not queue:
                worst = eta / eta_tol + change / tol
                worst[np.isin(w, used)] = 0.0
                queue.append(float(w[np.argmax(worst)]))
        info["poles"] = [float(p) for p in used]
        info["basis_size"] = int(proj.size)
        if vg_static is not None:
            remember_static(mats, vg_static)
        if (~pos).any():
            out[~pos] = static_schur(mats)
        if not len(w):
            return out
        # Frequencies the projection did not certify: one complex LU each (exact, bounded cost).
        uncertified = (eta >= eta_tol) | (change >= tol)
        info["max_eta"] = float(eta.max())
        if proj.size < m and uncertified.any():  # (a complete basis is exact)
            # in the dofs' own order: these frequencies get exactly what method="lu" gives
            lu_pencil = PencilLU(*reduced_blocks(mats, remove_translation=contact))
            for idx in np.flatnonzero(uncertified):
                lu = lu_pencil.factor(w[idx])
                rhs = lu_pencil.kg + 1j * w[idx] * lu_pencil.bg
                s[idx] = rhs @ lu.solve(rhs)
            info["direct_solves"] = int(uncertified.sum())
        out[pos] = mats.kgg + 1j * w * mats.bgg - s
        return out
    finally:
        pencil.close()
