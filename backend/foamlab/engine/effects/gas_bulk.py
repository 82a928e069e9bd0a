"""Gas-bulk effect (optional, beyond the paper): liquid-mediated exchange in wetter foams.

Mean-field Lifshitz–Slyozov-like term (docs/model.md §1): ``dV_i/dt = K_b a_i (1/R_m - 1/R_i)``,
with
``a_i`` the bubble's free (non-contact) surface, approximated as its full surface (``2 pi R``
in 2D, ``4 pi R^2`` in 3D) minus its contact areas ``A_ij`` (clipped at 0), and
``1/R_m = sum_i a_i / R_i / sum_i a_i`` so that ``sum_i dV_i/dt = 0``.
``K_b = gas_bulk_ratio * K``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..laws import contact_area
from .base import Effect, Evaluation


@njit(cache=True)
def free_surface(d, pi, pj, rad, dim, out):
    """out[i] = max(S_i - sum_j A_ij, 0): the free surface of each bubble."""
    n = rad.shape[0]
    for i in range(n):
        out[i] = 2.0 * math.pi * rad[i] if dim == 2 else 4.0 * math.pi * rad[i] ** 2
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        a = contact_area(d[q], rad[i], rad[j], dim)
        out[i] -= a
        out[j] -= a
    for i in range(n):
        if out[i] < 0.0:
            out[i] = 0.0


@njit(cache=True)
def bulk_rates(rad, a, k_bulk, dv):
    """Add K_b a_i (1/R_m - 1/R_i) to dv [n]; bubbles of radius 0 take no part."""
    sa = 0.0
    sc = 0.0
    for i in range(rad.shape[0]):
        if rad[i] > 0.0:
            sa += a[i]
            sc += a[i] / rad[i]
    if sa <= 0.0:
        return
    inv_rm = sc / sa
    for i in range(rad.shape[0]):
        if rad[i] > 0.0:
            dv[i] += k_bulk * a[i] * (inv_rm - 1.0 / rad[i])


class GasBulk(Effect):
    """Mean-field exchange through the liquid, strength ``gas_bulk_ratio * K``."""

    name = "gas_bulk"
    description = ("mean-field gas exchange through the liquid with every bubble's free "
                   "surface, strength physics.gas_bulk_ratio * K (wetter foams)")
    moves_volumes = True
    needs_pairs = True
    exchanges_gas = True

    def add_volume_rates(self, ev: Evaluation, dv) -> None:
        a = np.empty(ev.rad.shape[0])
        _, d, _ = ev.geometry()
        free_surface(d, ev.pi, ev.pj, ev.rad, ev.x.shape[1], a)
        bulk_rates(ev.rad, a, self.consts.gas_bulk_ratio * self.consts.k_film, dv)
