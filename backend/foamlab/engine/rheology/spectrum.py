"""G*(omega) of a frozen packing on a frequency grid, and its result object (docs/model.md §4, §6).

Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .blas import serial_blas
from .matrices import response_matrices
from .solvers import complex_modulus, static_schur


def _float_list(a):
    return [float(v) for v in np.asarray(a, dtype=np.float64)]


@dataclass(frozen=True)
class GStarSpectrum:
    """Storage and loss moduli on a frequency grid (Tighe 2011).

    ``omega [k]`` in 1/(mechanical time); ``g_prime``, ``g_double_prime`` [k]; ``g0`` static
    modulus ``G'(omega -> 0)``; ``g_aff = K_gg/V`` affine modulus; ``tau_r`` = 1/omega_x at the
    genuine crossing ``G' = G''`` (:func:`genuine_crossing_time`; ``None`` if there is none);
    ``n_rattlers``, ``n_contacts`` (among non-rattlers); ``damping``; ``unjammed``: no rigid
    backbone (no non-rattler left, or ``|G0| <= G0_ZERO * G_aff``: G = 0 is the answer);
    ``solver``: ``"<method>/<backend>"`` used (:func:`~.solvers.complex_modulus`).
    Moduli in f0/length^(dim-1).
    """

    omega: np.ndarray
    g_prime: np.ndarray
    g_double_prime: np.ndarray
    g0: float
    g_aff: float
    tau_r: float | None
    n_rattlers: int
    n_contacts: int
    damping: str
    unjammed: bool = False
    solver: str = ""  # "<method>/<backend>" that computed it, e.g. "krylov/pardiso"

    def to_dict(self, t=None, t_star=None, epsilon=None) -> dict:
        """The docs/model.md §6 ``gstar.json`` record (plain floats and lists).

        ``omega_t_star = omega / epsilon``: frequency in units of 1/t* (``t* = epsilon t``);
        ``None`` when ``epsilon`` is not given.
        """
        omega_t_star = None if epsilon is None else _float_list(self.omega / float(epsilon))
        return {
            "t": None if t is None else float(t),
            "t_star": None if t_star is None else float(t_star),
            "omega": _float_list(self.omega),
            "omega_t_star": omega_t_star,
            "g_prime": _float_list(self.g_prime),
            "g_double_prime": _float_list(self.g_double_prime),
            "g0": float(self.g0),
            "g_aff": float(self.g_aff),
            "tau_r": None if self.tau_r is None else float(self.tau_r),
            "n_rattlers": int(self.n_rattlers),
            "damping": self.damping,
            "unjammed": bool(self.unjammed),
            "solver": self.solver,
        }


# |G0| at most this fraction of G_aff counts as G0 = 0 (no rigid backbone); also the noise level
# of G' - G'' below which a sign change is not a crossing.
G0_ZERO = 1e-8


def genuine_crossing_time(omega, g_prime, g_double_prime, g0, g_aff, tol=G0_ZERO):
    """``tau_r`` of docs/rheology.md's rule, or ``None``: the spectrum is solid-like
    (``G0 > tol G_aff``), the lowest grid frequency has ``G' > G''`` (the plateau is on the
    grid), and ``G' - G''`` changes sign from ``+`` to ``-`` between two grid points where
    ``|G' - G''| > tol G_aff`` and both ``G'`` are positive; the lowest such crossing
    (:func:`crossing_time` interpolation). Convergence of the relaxation is the caller's part
    (the probe nulls ``tau_r`` of an unconverged state)."""
    noise = tol * abs(float(g_aff))
    if not g0 > noise:
        return None
    omega = np.asarray(omega, dtype=np.float64)
    order = np.argsort(omega)
    w = omega[order]
    g1 = np.asarray(g_prime, dtype=np.float64)[order]
    g2 = np.asarray(g_double_prime, dtype=np.float64)[order]
    pos = w > 0
    w, g1, g2 = w[pos], g1[pos], g2[pos]
    diff = g1 - g2
    if len(w) < 2 or not diff[0] > noise:
        return None
    big = np.flatnonzero(np.abs(diff) > noise)
    for a, b in zip(big[:-1], big[1:], strict=True):
        if diff[a] > 0.0 > diff[b] and g1[a] > 0.0 and g1[b] > 0.0:
            return crossing_time(w[a:b + 1], g1[a:b + 1], g2[a:b + 1])
    return None


def crossing_time(omega, g_prime, g_double_prime):
    """``tau_r = 1/omega_x`` at the lowest-frequency sign change of ``G' - G''``, or ``None``.

    Interpolates ``log(G'/G'')`` linearly in ``log omega`` between the bracketing grid points
    (linear interpolation of ``G' - G''`` where a modulus is not positive). Only ``omega > 0``.
    """
    omega = np.asarray(omega, dtype=np.float64)
    order = np.argsort(omega)
    w, g1, g2 = omega[order], np.asarray(g_prime)[order], np.asarray(g_double_prime)[order]
    pos = w > 0
    w, g1, g2 = w[pos], g1[pos], g2[pos]
    diff = g1 - g2
    nz = np.flatnonzero(diff != 0.0)  # exact ties are not crossings by themselves
    for a, b in zip(nz[:-1], nz[1:], strict=True):
        if diff[a] * diff[b] < 0.0:
            la, lb = math.log(w[a]), math.log(w[b])
            if min(g1[a], g1[b], g2[a], g2[b]) > 0.0:
                ya = math.log(g1[a] / g2[a])
                yb = math.log(g1[b] / g2[b])
            else:
                ya, yb = diff[a], diff[b]
            lx = la + (lb - la) * ya / (ya - yb)
            return 1.0 / math.exp(lx)
    return None


def gstar_spectrum(
    positions,
    radii,
    box,
    *,
    f0,
    omega,
    damping="contact",
    tilt=0.0,
    mu0=1.0,
    pairs=None,
    rij=None,
    method="auto",
) -> GStarSpectrum:
    """Complex shear modulus ``G*(omega) = G' + i G''`` of a frozen packing (docs/model.md §4).

    Parameters
    ----------
    positions : [n, dim] bubble centres (dim 2 or 3), box units.
    radii : [n] radii.
    box : [dim] side lengths; ``tilt`` the Lees–Edwards strain (x offset ``tilt*Ly``).
    f0 : force scale F0 (contact stiffness ``k = f0/s``).
    omega : [k] angular frequencies >= 0 in 1/(mechanical time); ``omega = 0`` gives ``G0``.
    damping : ``"contact"`` or ``"mean_field"`` (module doc); ``mu0`` the drag coefficient ``b``.
    pairs, rij : optional contacts ``[m, 2]`` (i<j) and ``r_ij = x_j - x_i`` ``[m, dim]``;
        found with the neighbour module otherwise.
    method : ``"auto"``, ``"lu"``, ``"krylov"`` or ``"modal"`` (see ``complex_modulus``); all exact.

    Returns a ``GStarSpectrum``. Solves ``(K + i omega B) q = sigma V e_gamma`` via the Schur
    complement ``G* = (A_gg - A_gp A_pp^-1 A_pg)/V``, after removing rattlers and projecting
    out rigid translations; see Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303.
    An unjammed packing (no non-rattlers) gives ``G* = 0`` exactly and ``unjammed`` true.
    """
    mats = response_matrices(
        positions, radii, box, f0=f0, damping=damping, tilt=tilt, mu0=mu0, pairs=pairs, rij=rij
    )
    omega = np.atleast_1d(np.asarray(omega, dtype=np.float64)).copy()
    info: dict = {}
    gstar = complex_modulus(mats, omega, method=method, info=info)
    with serial_blas():
        g0 = static_schur(mats) / mats.volume
    g1 = gstar.real.copy()
    g2 = gstar.imag.copy()
    g_aff = float(mats.kgg / mats.volume)
    unjammed = len(mats.active) == 0 or abs(float(g0)) <= G0_ZERO * abs(g_aff)
    return GStarSpectrum(
        omega=omega,
        g_prime=g1,
        g_double_prime=g2,
        g0=float(g0),
        g_aff=g_aff,
        tau_r=None if unjammed else genuine_crossing_time(omega, g1, g2, float(g0), g_aff),
        n_rattlers=mats.n_rattlers,
        n_contacts=mats.n_contacts,
        damping=damping,
        unjammed=bool(unjammed),
        solver=f"{info.get('method', method)}/{info.get('backend', '')}",
    )
