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
from numba import njit, prange

from ..laws import contact_area
from ..parallel import BUBBLE_BLOCK, MIN_BUBBLES, MIN_PAIRS, threaded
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


@njit(parallel=True, cache=True)
def _area_pair_terms(d, pi, pj, rad, dim, area):
    for q in prange(pi.shape[0]):
        area[q] = contact_area(d[q], rad[pi[q]], rad[pj[q]], dim)


@njit(parallel=True, cache=True)
def _free_surface_gather(area, start, inc, rad, dim, out):
    """Threaded :func:`free_surface`: each bubble's contact areas in pair-list order."""
    for i in prange(rad.shape[0]):
        v = 2.0 * math.pi * rad[i] if dim == 2 else 4.0 * math.pi * rad[i] ** 2
        for k in range(start[i], start[i + 1]):
            v -= area[inc[k] >> 1]
        out[i] = 0.0 if v < 0.0 else v


def free_surface_auto(d, pairs, rad, dim, out):
    """:func:`free_surface`, threaded for large pair lists (the same result)."""
    if not threaded(pairs.n_pairs, MIN_PAIRS):
        free_surface(d, pairs.pi, pairs.pj, rad, dim, out)
        return
    area = pairs.scratch()
    _area_pair_terms(d, pairs.pi, pairs.pj, rad, dim, area)
    start, inc = pairs.incidence(rad.shape[0])
    _free_surface_gather(area, start, inc, rad, dim, out)


@njit(cache=True)
def _bulk_sums(rad, a, lo, hi):
    sa = 0.0
    sc = 0.0
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        if rad[i] > 0.0:
            sa += a[i]
            sc += a[i] / rad[i]
    return sa, sc


@njit(cache=True)
def _bulk_apply(rad, a, k_bulk, inv_rm, dv, lo, hi):
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        if rad[i] > 0.0:
            dv[i] += k_bulk * a[i] * (inv_rm - 1.0 / rad[i])


@njit(cache=True)
def bulk_rates(rad, a, k_bulk, dv):
    """Add K_b a_i (1/R_m - 1/R_i) to dv [n]; bubbles of radius 0 take no part (the sums in
    blocks of BUBBLE_BLOCK bubbles, block sums in order: :mod:`foamlab.engine.parallel`)."""
    n = rad.shape[0]
    sa = 0.0
    sc = 0.0
    for b in range((n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK):
        pa, pc = _bulk_sums(rad, a, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))
        sa += pa
        sc += pc
    if sa <= 0.0:
        return
    _bulk_apply(rad, a, k_bulk, sc / sa, dv, np.int64(0), n)


@njit(parallel=True, cache=True)
def _bulk_rates_par(rad, a, k_bulk, dv):
    n = rad.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    psa = np.zeros(nb)
    psc = np.zeros(nb)
    for b in prange(nb):
        psa[b], psc[b] = _bulk_sums(rad, a, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))
    sa = 0.0
    sc = 0.0
    for b in range(nb):
        sa += psa[b]
        sc += psc[b]
    if sa <= 0.0:
        return
    inv_rm = sc / sa
    for b in prange(nb):
        _bulk_apply(rad, a, k_bulk, inv_rm, dv, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))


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
        free_surface_auto(d, ev.pairs, ev.rad, ev.x.shape[1], a)
        kern = _bulk_rates_par if threaded(ev.rad.shape[0], MIN_BUBBLES) else bulk_rates
        kern(ev.rad, a, self.consts.gas_bulk_ratio * self.consts.k_film, dv)
