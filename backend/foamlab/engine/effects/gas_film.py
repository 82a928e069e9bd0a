"""Gas-film effect: coarsening by gas diffusion through the films between touching bubbles.

Gardiner, Dlugogorski & Jameson, J. Rheol. 44, 1057 (2000), doi:10.1122/1.551130; docs/model.md §1:
``dV_i/dt = K sum_j A_ij (1/R_j - 1/R_i)`` over touching pairs, with the contact "area"
``A_ij = 2h`` (2D chord) or ``pi h^2`` (3D disk), ``h^2 = R_i^2 - ((d^2 + R_i^2 - R_j^2)/(2d))^2``,
and ``h^2 = min(R_i, R_j)^2`` when one centre lies inside the other bubble.
Each pair's flux is added to one bubble and subtracted from the other, so sum V is conserved.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..laws import contact_area
from ..parallel import GATHER_BLOCK, MIN_PAIRS, threaded
from .base import Effect, Evaluation


@njit(cache=True)
def film_rates(d, s, pi, pj, rad, k_film, dim, dv):
    """Add the film flux of every touching listed pair to dv [n] (d, s as in the pair
    geometry)."""
    for q in range(pi.shape[0]):
        if d[q] >= s[q]:
            continue
        i = pi[q]
        j = pj[q]
        ri = rad[i]
        rj = rad[j]
        if ri <= 0.0 or rj <= 0.0:
            continue
        flux = k_film * contact_area(d[q], ri, rj, dim) * (1.0 / rj - 1.0 / ri)
        dv[i] += flux
        dv[j] -= flux


@njit(parallel=True, cache=True)
def _film_pair_terms(d, s, pi, pj, rad, k_film, dim, flux):
    """Threaded pair pass: each pair's film flux (into its i), NaN where
    :func:`film_rates` skips the pair."""
    for q in prange(pi.shape[0]):
        ri = rad[pi[q]]
        rj = rad[pj[q]]
        if d[q] >= s[q] or ri <= 0.0 or rj <= 0.0:
            flux[q] = np.nan
        else:
            flux[q] = k_film * contact_area(d[q], ri, rj, dim) * (1.0 / rj - 1.0 / ri)


@njit(cache=True)
def _film_gather_range(flux, start, inc, dv, lo, hi):
    """Bubbles [lo, hi) of :func:`_film_gather`: the sum in a register from the current value
    (the serial sequence of additions), ``a - f`` written ``a + (-1) f`` (exact), a skipped
    pair (NaN) dropped by a select instead of a branch (a quarter to a third of the listed
    pairs are not in contact, in no predictable pattern: the branch measured 1.8-3x slower),
    unsigned index."""
    for i in range(np.uint64(lo), np.uint64(hi)):
        v = dv[i]
        for k in range(np.uint64(start[i]), np.uint64(start[i + 1])):
            e = inc[k]
            f = flux[np.uint64(e >> 1)]
            t = v + (-1.0 if e & 1 else 1.0) * f
            v = t if f == f else v
        dv[i] = v


@njit(parallel=True, cache=True)
def _film_gather(flux, start, inc, dv):
    """Threaded per-bubble pass: each bubble's fluxes in pair-list order (the bits of
    :func:`film_rates`), in blocks of GATHER_BLOCK bubbles."""
    n = dv.shape[0]
    for b in prange((n + GATHER_BLOCK - 1) // GATHER_BLOCK):
        _film_gather_range(flux, start, inc, dv, b * GATHER_BLOCK,
                           min(n, (b + 1) * GATHER_BLOCK))


def film_rates_auto(d, s, pairs, rad, k_film, dim, dv):
    """:func:`film_rates`, threaded for large pair lists (the same result)."""
    if not threaded(pairs.n_pairs, MIN_PAIRS):
        film_rates(d, s, pairs.pi, pairs.pj, rad, k_film, dim, dv)
        return
    flux = pairs.scratch()
    _film_pair_terms(d, s, pairs.pi, pairs.pj, rad, k_film, dim, flux)
    start, inc = pairs.incidence(dv.shape[0])
    _film_gather(flux, start, inc, dv)


class GasFilm(Effect):
    """Pairwise gas exchange through contact films (the paper's coarsening)."""

    name = "gas_film"
    description = ("coarsening: gas diffuses through the films between touching bubbles "
                   "(permeability K = epsilon <R_in>^2; t* runs)")
    moves_volumes = True
    needs_pairs = True
    exchanges_gas = True

    def add_volume_rates(self, ev: Evaluation, dv) -> None:
        _, d, s = ev.geometry()
        film_rates_auto(d, s, ev.pairs, ev.rad, self.consts.k_film, ev.x.shape[1], dv)
