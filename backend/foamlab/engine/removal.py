"""Removal of vanished bubbles with their gas handed on (docs/model.md §1).

A bubble whose radius falls below ``r_min <R_in>`` is removed; its remaining gas goes to the
bubbles it touches in proportion to contact area, or to all remaining bubbles uniformly if it
touches none, so ``sum V`` is unchanged up to round-off. The integrator lands a step on the
time a bubble's volume reaches the removal volume (:mod:`foamlab.engine.integrators`); such a
bubble is named by id (``landed``) and removed even if round-off left its radius a hair above
the threshold.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .laws import contact_area


@njit(cache=True)
def contact_areas_of(k, d, pi, pj, rad, dim):
    """(partners, areas) of bubble k's contacts among the listed pairs (d: pair distances)."""
    partners = np.empty(pi.shape[0], np.int64)
    areas = np.empty(pi.shape[0])
    c = 0
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        if i != k and j != k:
            continue
        a = contact_area(d[q], rad[i], rad[j], dim)
        if a > 0.0:
            partners[c] = j if i == k else i
            areas[c] = a
            c += 1
    return partners[:c], areas[:c]


def remove_vanished(state, pairs, threshold: float, landed=None) -> int:
    """Remove every bubble with radius below ``threshold``, and those whose ids are in
    ``landed``, smallest first; returns how many.

    The pair list is used for contacts (it must be valid for ``state``) and is invalidated.
    """
    marked = {int(i) for i in landed} if landed is not None else set()
    removed = 0
    while state.n > 0:
        k = int(state.rad.argmin())
        if not float(state.rad[k]) < threshold:
            if not marked:
                break
            idx = np.flatnonzero(np.isin(state.ids, np.fromiter(marked, np.int64)))
            if idx.size == 0:
                break
            k = int(idx[np.argmin(state.rad[idx])])
        marked.discard(int(state.ids[k]))
        gas = float(state.vol[k])
        if state.n > 1:
            _, d, _ = pairs.geometry(state.x, state.rad, state.box, state.tilt)
            partners, areas = contact_areas_of(k, d, pairs.pi, pairs.pj, state.rad, state.dim)
            if areas.size:
                state.vol[partners] += gas * (areas / areas.sum())
            else:
                others = np.arange(state.n) != k
                state.vol[others] += gas / (state.n - 1)
        keep = np.arange(state.n) != k
        state.x = state.x[keep]
        state.vol = state.vol[keep]
        state.ids = state.ids[keep]
        state.sync_radii()
        removed += 1
        # re-index the pair list without a rebuild (positions are unchanged)
        pairs.drop_particle(k)
    return removed
