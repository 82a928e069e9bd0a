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
import scipy.sparse.linalg as spla

from .direct import RESIDUAL_TOL, SymmetricPencil
from .matrices import ResponseMatrices
from .pencil import PencilLU, reduced_blocks, remember_static, static_schur

#: Block Arnoldi steps per pole (two vectors each: from K_pg and B_pg). Measured on 3D
#: N = 3000 packings (relaxed and jittered lattice, 60 frequencies 1e-5..10): depths 16-20
#: were the fastest (one real factorisation costs about as much as 12 block steps); every
#: depth from 12 to 32 agreed with the complex-pole solver to < 1e-12.
DEPTH = 20
#: Checkpoints (projected solve and change test) every this many block steps.
CHECK_EVERY = 4

def _orthonormal_columns(basis, new):
    """Columns of ``new`` orthonormalised against ``basis`` and each other.

    Classical Gram–Schmidt, repeated once where a column lost more than half its norm
    ("twice is enough"), then a QR of the block; columns that fall below 1e-10 of their
    original norm (already in the span) are dropped.
    """
    norm0 = np.linalg.norm(new, axis=0)
    if basis.shape[1]:
        new = new - basis @ (basis.T @ new)
        if np.any(np.linalg.norm(new, axis=0) < 0.5 * norm0):
            new = new - basis @ (basis.T @ new)
    q, r = np.linalg.qr(new)
    keep = np.abs(np.diag(r)) > 1e-10 * max(float(norm0.max()), 1e-300)
    q = q[:, keep]
    if q.shape[1] and basis.shape[1]:  # the dropped directions may leave round-off behind
        q = q - basis @ (basis.T @ q)
        q /= np.linalg.norm(q, axis=0)
    return q


class _Projection:
    """The growing basis ``W`` with ``K W``, ``B W`` and the projected G* on the grid."""

    def __init__(self, kmat, bmat, kg, bg, w):
        self.kmat, self.bmat, self.kg, self.bg, self.w = kmat, bmat, kg, bg, w
        self.m = kmat.shape[0]
        self.size = 0
        self._buf = [np.zeros((self.m, 0), order="F") for _ in range(3)]
        self.a_norm = np.sqrt(np.dot(kg, kg) + (w * np.linalg.norm(bg)) ** 2)
        self.k_norm = float(spla.norm(kmat, 1))
        self.b_norm = float(spla.norm(bmat, 1))

    @property
    def basis(self):
        return self._buf[0][:, : self.size]

    @property
    def kw(self):
        return self._buf[1][:, : self.size]

    @property
    def bw(self):
        return self._buf[2][:, : self.size]

    def add(self, q):
        """Append the orthonormal columns ``q``; returns ``B q`` (the next block's input)."""
        k, n = self.size, q.shape[1]
        if k + n > self._buf[0].shape[1]:
            cap = max(2 * self._buf[0].shape[1], k + n, 32)
            for i, old in enumerate(self._buf):
                grown = np.zeros((self.m, cap), order="F")
                grown[:, :k] = old[:, :k]
                self._buf[i] = grown
        bq = self.bmat @ q
        self._buf[0][:, k:k + n] = q
        self._buf[1][:, k:k + n] = self.kmat @ q
        self._buf[2][:, k:k + n] = bq
        self.size = k + n
        return bq

    def solve(self):
        """``(s [k], coef, z)``: ``s = a^T x`` from the projected pencil at every frequency."""
        kr = self.basis.T @ self.kw
        br = self.basis.T @ self.bw
        lam, z = scipy.linalg.eigh(0.5 * (kr + kr.T), 0.5 * (br + br.T), check_finite=False)
        c = z.T @ (self.basis.T @ self.kg)
        d = z.T @ (self.basis.T @ self.bg)
        iw = 1j * self.w[:, None]
        num = c[None, :] + iw * d[None, :]
        coef = num / (lam[None, :] + iw)
        return (num * coef).sum(axis=1), coef, z

    def backward_error(self, coef, z):
        """``eta [k]``: normwise backward error of the projected solution (true residual)."""
        yr = coef.real @ z.T
        yi = coef.imag @ z.T
        wcol = self.w[:, None]
        res_re = self.kg[None, :] - yr @ self.kw.T + wcol * (yi @ self.bw.T)
        res_im = wcol * self.bg[None, :] - yi @ self.kw.T - wcol * (yr @ self.bw.T)
        res = np.sqrt((res_re**2).sum(axis=1) + (res_im**2).sum(axis=1))
        x_norm = np.sqrt((yr**2).sum(axis=1) + (yi**2).sum(axis=1))
        return res / ((self.k_norm + self.w * self.b_norm) * x_norm + self.a_norm)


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
    LU because the projection did not certify them) and ``max_eta``.
    """
    contact = mats.damping == "contact"
    kpp, kpg, bpp, bpg = reduced_blocks(mats, remove_translation=contact)
    m = kpp.shape[0]
    info = {} if info is None else info
    info.update(method="krylov", backend=None, poles=[], basis_size=0, direct_solves=0,
                max_eta=0.0)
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

        def evaluate():
            nonlocal s, change, eta, evaluated
            s_new, coef, z = proj.solve()
            change = np.abs(s_new - s) / np.maximum(
                np.abs(mats.kgg + 1j * w * mats.bgg - s_new), 1e-300)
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
                q = _orthonormal_columns(proj.basis, block)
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
            lu_pencil = PencilLU(kpp, kpg, bpp, bpg)
            for idx in np.flatnonzero(uncertified):
                lu = lu_pencil.factor(w[idx])
                rhs = lu_pencil.kg + 1j * w[idx] * lu_pencil.bg
                s[idx] = rhs @ lu.solve(rhs)
            info["direct_solves"] = int(uncertified.sum())
        out[pos] = mats.kgg + 1j * w * mats.bgg - s
        return out
    finally:
        pencil.close()
