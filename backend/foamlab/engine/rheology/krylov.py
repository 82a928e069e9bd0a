"""Adaptive rational Krylov solver for ``V G*(omega)`` on a whole frequency grid (docs/model.md §4).

A few sparse LU factorisations (poles) serve every frequency of the grid; the result is
certified by the true residual at each grid frequency, and frequencies the projection does not
certify are solved by direct LU. Rational Krylov spaces for frequency responses: Ruhe, Linear
Algebra Appl. 58, 391 (1984), doi:10.1016/0024-3795(84)90221-0; the response problem is that of
Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse.linalg as spla

from .matrices import ResponseMatrices
from .pencil import PencilLU, reduced_blocks, static_schur

#: Shift-and-invert powers per start vector and pole. Measured on relaxed 2D (300, 2000
#: bubbles) and 3D (1000 bubbles) packings, 40 frequencies: depths 6-10 were the fastest
#: (deeper spaces lose orthogonality, certify fewer frequencies and fall back to direct LU:
#: depth 14-20 took 2-7x longer); depth 8 agrees with one LU per frequency to ~1e-13.
KRYLOV_DEPTH = 8


def schur_rational_krylov(
    mats: ResponseMatrices,
    omega: np.ndarray,
    tol: float = 1e-11,
    eta_tol: float = 1e-6,
    max_poles: int | None = None,
) -> np.ndarray:
    """``V G*(omega)`` by Galerkin projection on an adaptive rational Krylov space.

    The particle response ``x(omega) = A_pp(omega)^-1 a(omega)``, ``a = K_pg + i omega B_pg``,
    is sought in a real orthonormal basis ``W`` built from shift-and-invert vectors
    ``A(omega_p)^-1 a``, ``(A(omega_p)^-1 B)^k A(omega_p)^-1 a`` at a few poles ``omega_p``.
    The projected pencil ``(W^T K W, W^T B W)`` is diagonalised once per basis, which gives every
    frequency at O(k) cost. Because ``A`` is complex symmetric and the basis is real, the error
    of ``s = a^T x`` is ``r^T A^-1 r`` (quadratic in the residual ``r``). Each pass computes the
    true residual ``r(omega) = a - A W y`` at every grid frequency and its normwise backward
    error ``eta = |r| / (|A| |x| + |a|)``; the next pole goes to the worst frequency, until
    ``eta < eta_tol`` everywhere (so the quadratic error is ~eta^2) *and* ``V G*`` changed by
    less than ``tol`` (relative) at every frequency in the last pass. After ``max_poles``
    (default: a fifth of the grid) the frequencies still uncertified are solved by direct LU.
    Relaxed packings converge in 4-6 poles; measured against one LU per frequency: 1e-12
    relative or better on 2D/3D packings of 10^3..10^4 bubbles.

    The Krylov depth per pole is fixed (:data:`KRYLOV_DEPTH` shift-and-invert powers per start
    vector), so the basis, and G* to the last
    bit, depend only on the problem: two runs of the same packing give identical spectra.
    (The depth used to follow the measured time of the first factorisation against one solve,
    which made G* differ between runs at round-off level.) ``omega [k] >= 0``; returns
    ``V G*`` ``[k]`` complex.
    """
    kpp, kpg, bpp, bpg = reduced_blocks(mats, remove_translation=mats.damping == "contact")
    m = kpp.shape[0]
    if m == 0 or not (np.any(kpg) or np.any(bpg)):
        return mats.kgg + 1j * omega * mats.bgg
    pos = omega > 0
    w = omega[pos]
    out = np.empty(len(omega), dtype=np.complex128)
    if (~pos).any():
        out[~pos] = static_schur(mats)
    if len(w) == 0:
        return out
    lw = np.log(w)
    # First poles log-spaced over the grid (about one per two decades), then greedy.
    n_first = int(min(len(w), max(1, np.ceil((lw.max() - lw.min()) / np.log(100.0)))))
    if n_first > 1:
        queue = list(np.exp(np.linspace(lw.min(), lw.max(), n_first + 2)[1:-1]))
    else:
        queue = [float(np.exp(0.5 * (lw.min() + lw.max())))]
    pencil = PencilLU(kpp, kpg, bpp, bpg)
    first_lu = pencil.factor(queue[0])  # also fixes the ordering for all later poles
    kg, bg, kmat, bmat = pencil.kg, pencil.bg, pencil.k, pencil.b
    starts = [kg, bg] if np.any(bg) else [kg]
    a_norm = np.sqrt(np.dot(kg, kg) + (w * np.linalg.norm(bg)) ** 2)
    k_norm = float(spla.norm(kmat, 1))
    b_norm = float(spla.norm(bmat, 1))
    vg_static = mats.kgg
    basis = np.zeros((m, 0))
    kw = np.zeros((m, 0))
    bw = np.zeros((m, 0))
    # Past this many poles one LU per remaining frequency is cheaper than more projection.
    pole_budget = max_poles if max_poles is not None else max(4, len(w) // 5)
    # depth from the problem only (never from timings): G* is reproducible to the bit
    depth = KRYLOV_DEPTH
    used = []
    s = np.zeros(len(w), dtype=np.complex128)
    while queue:
        pole = queue.pop(0)
        used.append(pole)
        if first_lu is not None:
            lu, first_lu = first_lu, None
        else:
            lu = pencil.factor(pole)
        vecs = []
        block = [lu.solve(v + 0j) for v in starts]
        for _ in range(depth):
            for v in block:
                vecs.append(v.real)
                vecs.append(v.imag)
            block = [lu.solve(bmat @ v) for v in block]
        new = np.array(vecs).T
        for _ in range(2):  # classical Gram–Schmidt, twice
            new -= basis @ (basis.T @ new)
        q, r = np.linalg.qr(new)
        diag = np.abs(np.diag(r))
        q = q[:, diag > 1e-13 * max(diag.max(), 1e-300)]
        q -= basis @ (basis.T @ q)
        q, r = np.linalg.qr(q)
        q = q[:, np.abs(np.diag(r)) > 1e-8]  # unit columns that survive re-projection
        if q.shape[1] == 0:
            break
        q -= basis @ (basis.T @ q)
        q /= np.linalg.norm(q, axis=0)
        basis = np.hstack([basis, q])
        kw = np.hstack([kw, kmat @ q])
        bw = np.hstack([bw, bmat @ q])
        kr = basis.T @ kw
        br = basis.T @ bw
        lam, z = scipy.linalg.eigh(0.5 * (kr + kr.T), 0.5 * (br + br.T), check_finite=False)
        c = z.T @ (basis.T @ kg)
        d = z.T @ (basis.T @ bg)
        iw = 1j * w[:, None]
        num = c[None, :] + iw * d[None, :]
        coef = num / (lam[None, :] + iw)
        s_new = (num * coef).sum(axis=1)
        change = np.abs(s_new - s) / np.maximum(np.abs(vg_static + 1j * w * mats.bgg - s_new),
                                                 1e-300)
        s = s_new
        # True residuals r = a - K W y - i w B W y (real arithmetic) and the normwise backward
        # error eta = |r| / (|A| |x| + |a|) at every grid frequency.
        yr = coef.real @ z.T
        yi = coef.imag @ z.T
        wcol = w[:, None]
        res_re = kg[None, :] - yr @ kw.T + wcol * (yi @ bw.T)
        res_im = wcol * bg[None, :] - yi @ kw.T - wcol * (yr @ bw.T)
        res = np.sqrt((res_re**2).sum(axis=1) + (res_im**2).sum(axis=1))
        x_norm = np.sqrt((yr**2).sum(axis=1) + (yi**2).sum(axis=1))
        eta = res / ((k_norm + w * b_norm) * x_norm + a_norm)
        if not queue:
            converged = eta.max() < eta_tol and change.max() < tol
            if converged or len(used) >= pole_budget or basis.shape[1] >= m:
                break
            worst = eta / eta_tol + change / tol
            worst[np.isin(w, used)] = 0.0
            queue.append(float(w[np.argmax(worst)]))
    # Frequencies the projection did not certify (stagnation, e.g. an unrelaxed packing whose
    # K_pp is indefinite) are solved directly: the result stays exact, at bounded cost.
    uncertified = (eta >= eta_tol) | (change >= tol)
    if basis.shape[1] < m:
        for idx in np.flatnonzero(uncertified):
            lu = pencil.factor(w[idx])
            rhs = kg + 1j * w[idx] * bg
            s[idx] = rhs @ lu.solve(rhs)
    out[pos] = mats.kgg + 1j * w * mats.bgg - s
    return out
