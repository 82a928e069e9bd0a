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
from ..parallel import MIN_PAIRS, owner_count, threaded, threads
from .base import Effect, Evaluation

FILM_STRIP = 512  # pairs tested for contact ahead of the flux loop


@njit(cache=True)
def _film_range(d, s, pi, pj, rad, k_film, dim, dv, lo, hi, jhi):
    """Pairs [lo, hi) of :func:`film_rates` (a pair's j only if ``jhi`` is None or
    ``j < jhi``, an unsigned bound: a threaded owner adds the others' first,
    :func:`_film_incoming`; None compiles without the test). In strips of
    :data:`FILM_STRIP` pairs: a branch-free loop lists a strip's touching pairs (both
    radii positive), then the fluxes of those alone are added, in pair order (the same
    additions as a loop that skips the others; 1.1x faster in 2D and 1.35-1.65x in 3D,
    where half the listed pairs touch: the skip's branch is unpredictable). Unsigned
    indices (no wraparound tests): 1.07x faster than signed ones, 2D N = 10^5."""
    qb = np.empty(FILM_STRIP, np.uint64)
    for a in range(np.uint64(lo), np.uint64(hi), np.uint64(FILM_STRIP)):
        b = min(np.uint64(hi), a + np.uint64(FILM_STRIP))
        nc = 0
        for q in range(a, b):
            qb[nc] = q
            # exactly the pairs a skipping loop keeps (NaN included: it must propagate)
            skip = (d[q] >= s[q]) | (rad[np.uint64(pi[q])] <= 0.0) | (rad[np.uint64(pj[q])] <= 0.0)
            nc += np.int64(not skip)
        for k in range(nc):
            q = qb[k]
            i = np.uint64(pi[q])
            j = np.uint64(pj[q])
            ri = rad[i]
            rj = rad[j]
            flux = k_film * contact_area(d[q], ri, rj, dim) * (1.0 / rj - 1.0 / ri)
            dv[i] += flux
            if jhi is None or j < jhi:
                dv[j] -= flux


@njit(cache=True)
def film_rates(d, s, pi, pj, rad, k_film, dim, dv):
    """Add the film flux of every touching listed pair to dv [n] (d, s as in the pair
    geometry)."""
    _film_range(d, s, pi, pj, rad, k_film, dim, dv, np.int64(0), pi.shape[0], None)


@njit(cache=True)
def _film_incoming(d, s, pi, pj, rad, k_film, dim, recv, estart, xin, dv, lo, hi):
    """Receivers [lo, hi) of an owner block: subtract the fluxes of their cross pairs (the
    bubble is the pair's j; computed here from the stored geometry) in pair order, before
    the owner's own pairs (the serial sequence of additions)."""
    for e0 in range(np.uint64(lo), np.uint64(hi)):
        k = np.uint64(recv[e0])
        v = dv[k]
        for e in range(np.uint64(estart[e0]), np.uint64(estart[e0 + 1])):
            q = np.uint64(xin[e])
            if d[q] >= s[q]:
                continue
            ri = rad[np.uint64(pi[q])]
            rj = rad[k]
            if ri <= 0.0 or rj <= 0.0:
                continue
            v -= k_film * contact_area(d[q], ri, rj, dim) * (1.0 / rj - 1.0 / ri)
        dv[k] = v


@njit(parallel=True, cache=True)
def _film_owned(d, s, pi, pj, rad, k_film, dim, bb, qq, rstart, recv, estart, xin, dv):
    """Threaded :func:`film_rates` over owner blocks (as the elastic scatter,
    :func:`foamlab.engine.effects.elastic.fused_elastic_threaded`), one parallel region:
    every owner its receivers' incoming fluxes, then its own pairs."""
    for o in prange(bb.shape[0] - 1):
        _film_incoming(d, s, pi, pj, rad, k_film, dim, recv, estart, xin, dv, rstart[o],
                       rstart[o + 1])
        _film_range(d, s, pi, pj, rad, k_film, dim, dv, qq[o], qq[o + 1], np.uint64(bb[o + 1]))


def film_rates_auto(d, s, pairs, rad, k_film, dim, dv):
    """:func:`film_rates`, threaded for large pair lists (the same result)."""
    part = None
    if threaded(pairs.n_pairs, MIN_PAIRS):
        part = pairs.owners(dv.shape[0], owner_count(pairs.n_pairs, threads()))
    if part is None or part[0].shape[0] < 3:
        film_rates(d, s, pairs.pi, pairs.pj, rad, k_film, dim, dv)
        return
    bb, qq, _, rstart, recv, estart, xin = part
    _film_owned(d, s, pairs.pi, pairs.pj, rad, k_film, dim, bb, qq, rstart, recv, estart, xin,
                dv)


class GasFilm(Effect):
    """Pairwise gas exchange through contact films (the paper's coarsening)."""

    name = "gas_film"
    description = ("coarsening: gas diffuses through the films between touching bubbles "
                   "(permeability K = epsilon <R_in>^2; t* runs)")
    moves_volumes = True
    needs_pairs = True
    exchanges_gas = True

    def add_volume_rates(self, ev: Evaluation, dv) -> None:
        if ev.film_done:
            return  # added in the elastic pass (Evaluation.film_k)
        _, d, s = ev.geometry()
        film_rates_auto(d, s, ev.pairs, ev.rad, self.consts.k_film, ev.x.shape[1], dv)
