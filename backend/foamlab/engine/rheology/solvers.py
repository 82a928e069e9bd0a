"""The G*(omega) solvers and their dispatcher :func:`complex_modulus` (docs/model.md §4).

All methods solve ``(K + i omega B) q = sigma V e_gamma`` through the Schur complement
``G*(omega) = (A_gg - A_gp A_pp^-1 A_pg) / V``, ``A = K + i omega B`` complex symmetric
(Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303), and are exact to
round-off: one sparse LU per frequency (the reference), dense modal decomposition (small
systems), real-pole rational Krylov (:mod:`.realkrylov`, large grids; real symmetric
factorisations by PARDISO or SuperLU, :mod:`.direct`) and the earlier complex-pole rational
Krylov (:mod:`.krylov`). ``omega`` ``[k]`` in 1/(mechanical time); the particle blocks are
reduced by :func:`.pencil.reduced_blocks`. docs/rheology.md "Solvers" describes the methods,
their error control and the backends.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .blas import serial_blas
from .krylov import schur_rational_krylov
from .matrices import ResponseMatrices
from .pencil import PencilLU, reduced_blocks, static_schur
from .realkrylov import schur_real_krylov

__all__ = ["METHODS", "complex_modulus", "schur_lu", "schur_modal", "static_schur"]

#: Accepted ``method`` values of :func:`complex_modulus`.
METHODS = ("auto", "lu", "krylov", "krylov_complex", "modal")

# Below this many particle degrees of freedom the dense generalised eigen-decomposition (modal)
# path is the cheapest for more than a handful of frequencies.
_MODAL_MAX_DOFS = 600
# With at most this many frequencies, one LU each is cheaper than building a Krylov space.
_LU_MAX_OMEGAS = 6


def schur_lu(mats: ResponseMatrices, omega: np.ndarray) -> np.ndarray:
    """``V G*(omega)`` by one sparse complex LU of ``A_pp`` per frequency (exact reference)."""
    kpp, kpg, bpp, bpg = reduced_blocks(mats, remove_translation=mats.damping == "contact")
    out = np.empty(len(omega), dtype=np.complex128)
    if kpp.shape[0] == 0:
        return mats.kgg + 1j * omega * mats.bgg
    pencil = PencilLU(kpp, kpg, bpp, bpg)
    for w_idx, w in enumerate(omega):
        if w == 0.0:
            out[w_idx] = static_schur(mats)
            continue
        lu = pencil.factor(w)
        rhs = pencil.kg + 1j * w * pencil.bg
        x = lu.solve(rhs)
        out[w_idx] = mats.kgg + 1j * w * mats.bgg - rhs @ x
    return out


def schur_modal(mats: ResponseMatrices, omega: np.ndarray) -> np.ndarray:
    """V G*(omega) from the dense generalised eigenproblem ``K_pp v = lambda B_pp v``.

    With ``V^T B V = I``: ``A_pp^-1 = V diag(1/(lambda + i omega)) V^T`` and
    ``V G* = A_gg - sum_k (c_k + i omega d_k)^2 / (lambda_k + i omega)``,
    ``c = V^T K_pg``, ``d = V^T B_pg``. Requires ``B_pp`` positive definite on the reduced dofs.
    """
    remove = mats.damping == "contact"
    kpp, kpg, bpp, bpg = reduced_blocks(mats, remove_translation=remove)
    if kpp.shape[0] == 0:
        return mats.kgg + 1j * omega * mats.bgg
    lam, vec = scipy.linalg.eigh(kpp.toarray(), bpp.toarray(), check_finite=False)
    c = vec.T @ kpg
    dd = vec.T @ bpg
    iw = 1j * omega[:, None]
    terms = (c[None, :] + iw * dd[None, :]) ** 2 / (lam[None, :] + iw)
    out = mats.kgg + 1j * omega * mats.bgg - terms.sum(axis=1)
    zero = omega == 0.0
    if zero.any():
        out[zero] = static_schur(mats)
    return out


def complex_modulus(mats: ResponseMatrices, omega, method="auto", backend=None,
                    info=None) -> np.ndarray:
    """``G*(omega)`` [len(omega)] complex, from assembled matrices; all methods are exact.

    ``method``:

    - ``"lu"``: one sparse complex LU of ``A_pp(omega)`` per frequency (the reference);
    - ``"krylov"``: real-pole rational Krylov projection (:mod:`.realkrylov`): a few real
      symmetric factorisations for the whole grid, certified by the true residual at every
      grid frequency, uncertified frequencies solved by complex LU;
    - ``"krylov_complex"``: the complex-pole rational Krylov solver (:mod:`.krylov`), a few
      complex LUs for the whole grid (the default before the real-pole solver);
    - ``"modal"``: dense generalised eigen-decomposition ``K_pp v = lambda B_pp v``, O(m^3) once
      and O(m) per frequency (small systems);
    - ``"auto"``: modal for small systems, LU for a handful of frequencies, else Krylov.

    ``backend`` (``"krylov"`` only): ``"auto"``/``None`` (``$FOAMLAB_GSTAR_BACKEND``, else
    PARDISO where the ``mkl`` package is installed, else SuperLU), ``"pardiso"`` or ``"scipy"``
    (:mod:`.direct`). ``info``: a dict, filled with ``method`` (the one used) and ``backend``
    (``"pardiso"``, ``"scipy"`` for SuperLU, ``"lapack"`` for the dense modal solver), and for
    ``"krylov"`` the poles, basis size, count of frequencies solved directly and the largest
    backward error (:func:`.realkrylov.schur_real_krylov`).
    """
    omega = np.atleast_1d(np.asarray(omega, dtype=np.float64))
    if np.any(omega < 0) or not np.all(np.isfinite(omega)):
        raise ValueError("omega must be finite and non-negative")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        if mats.n_dofs <= _MODAL_MAX_DOFS and len(omega) > _LU_MAX_OMEGAS:
            method = "modal"
        elif len(omega) <= _LU_MAX_OMEGAS:
            method = "lu"
        else:
            method = "krylov"
    info = {} if info is None else info
    info.clear()
    if method == "modal":  # dense O(m^3) eigen-decomposition: threads help here
        vg = schur_modal(mats, omega)
        info.update(method="modal", backend="lapack")
    elif method == "lu":
        with serial_blas():
            vg = schur_lu(mats, omega)
        info.update(method="lu", backend="scipy")
    elif method == "krylov":
        with serial_blas():
            vg = schur_real_krylov(mats, omega, backend=backend, info=info)
    else:
        with serial_blas():
            vg = schur_rational_krylov(mats, omega)
        info.update(method="krylov_complex", backend="scipy")
    return vg / mats.volume
