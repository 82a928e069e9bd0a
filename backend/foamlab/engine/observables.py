"""Observables of a state (docs/model.md §2): contacts, rattlers, z, contact areas, energy,
stresses.

Rattlers (docs/model.md §2): repeatedly remove every bubble with fewer than D+1 contacts until
none is
left to remove; ``z = 2 * contacts_among_remaining / remaining``.
Virial stresses per box volume V: ``pressure = (1/(D V)) sum_c f_c d_c``,
``shear_stress = (1/V) dE/dgamma = -(1/V) sum_c f_c r_x r_y / d`` (positive under positive
Lees–Edwards strain of a jammed packing).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .geometry import volume_of
from .laws import contact_area, harmonic_overlap
from .parallel import MIN_PAIRS, PAIR_BLOCK, threaded


@njit(cache=True)
def _contact_block(r, d, s, pi, pj, rad, f0, mask, area, lo, hi):
    """Contacts of pairs [lo, hi): fills mask and area there; returns (energy, sum f d,
    -sum f r_x r_y / d) of the block, each a running sum in pair order."""
    dim = r.shape[1]
    energy = 0.0
    vtr = 0.0
    vxy = 0.0
    for q in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        if d[q] >= s[q]:
            continue
        f, u = harmonic_overlap(d[q], s[q], f0)
        mask[q] = True
        area[q] = contact_area(d[q], rad[pi[q]], rad[pj[q]], dim)
        energy += u
        vtr += f * d[q]
        if d[q] > 0.0:
            vxy -= f * r[q, 0] * r[q, 1] / d[q]
    return energy, vtr, vxy


@njit(cache=True)
def contact_statistics(r, d, s, pi, pj, rad, f0):
    """From the pair geometry: (mask [p] of pairs in contact, area [p], energy,
    virial trace sum f d, virial xy -sum f r_x r_y / d); the sums in blocks of PAIR_BLOCK
    pairs, block sums in order (:mod:`foamlab.engine.parallel`)."""
    p = pi.shape[0]
    mask = np.zeros(p, np.bool_)
    area = np.zeros(p)
    energy = 0.0
    vtr = 0.0
    vxy = 0.0
    for b in range((p + PAIR_BLOCK - 1) // PAIR_BLOCK):
        e, t, x = _contact_block(r, d, s, pi, pj, rad, f0, mask, area, b * PAIR_BLOCK,
                                 min(p, (b + 1) * PAIR_BLOCK))
        energy += e
        vtr += t
        vxy += x
    return mask, area, energy, vtr, vxy


@njit(parallel=True, cache=True)
def _contact_statistics_par(r, d, s, pi, pj, rad, f0):
    """:func:`contact_statistics` on threads (the same blocks: the same result)."""
    p = pi.shape[0]
    nb = (p + PAIR_BLOCK - 1) // PAIR_BLOCK
    mask = np.zeros(p, np.bool_)
    area = np.zeros(p)
    part = np.zeros((nb, 3))
    for b in prange(nb):
        e, t, x = _contact_block(r, d, s, pi, pj, rad, f0, mask, area, b * PAIR_BLOCK,
                                 min(p, (b + 1) * PAIR_BLOCK))
        part[b, 0] = e
        part[b, 1] = t
        part[b, 2] = x
    energy = 0.0
    vtr = 0.0
    vxy = 0.0
    for b in range(nb):
        energy += part[b, 0]
        vtr += part[b, 1]
        vxy += part[b, 2]
    return mask, area, energy, vtr, vxy


@njit(cache=True)
def remove_rattlers(n, ci, cj, min_contacts):
    """Iteratively drop bubbles with fewer than ``min_contacts`` contacts.

    ci, cj: contact pairs. Returns (keep [n] bool, contacts among the kept).
    """
    deg = np.zeros(n, np.int64)
    for c in range(ci.shape[0]):
        deg[ci[c]] += 1
        deg[cj[c]] += 1
    # CSR adjacency
    start = np.zeros(n + 1, np.int64)
    for i in range(n):
        start[i + 1] = start[i] + deg[i]
    fill = start[:-1].copy()
    adj = np.empty(2 * ci.shape[0], np.int64)
    for c in range(ci.shape[0]):
        a = ci[c]
        b = cj[c]
        adj[fill[a]] = b
        fill[a] += 1
        adj[fill[b]] = a
        fill[b] += 1
    keep = np.ones(n, np.bool_)
    stack = np.empty(n, np.int64)
    top = 0
    for i in range(n):
        if deg[i] < min_contacts:
            keep[i] = False
            stack[top] = i
            top += 1
    while top > 0:
        top -= 1
        i = stack[top]
        for q in range(start[i], start[i + 1]):
            j = adj[q]
            if keep[j]:
                deg[j] -= 1
                if deg[j] < min_contacts:
                    keep[j] = False
                    stack[top] = j
                    top += 1
    kept_contacts = 0
    for c in range(ci.shape[0]):
        if keep[ci[c]] and keep[cj[c]]:
            kept_contacts += 1
    return keep, kept_contacts


def rattler_analysis(n: int, ci: np.ndarray, cj: np.ndarray, dim: int):
    """(keep mask [n], z of the non-rattlers, rattler fraction)."""
    keep, kc = remove_rattlers(n, ci.astype(np.int64), cj.astype(np.int64), dim + 1)
    remaining = int(keep.sum())
    z = 2.0 * kc / remaining if remaining else 0.0
    return keep, z, (n - remaining) / n if n else 0.0


def observe(state, pairs, consts, t_star: float) -> dict:
    """One series row (docs/model.md §2 column names) for ``state`` using the current pair list."""
    n, dim = state.n, state.dim
    vbox = float(np.prod(state.box))
    if n >= 2:
        pairs.ensure(state.x, state.rad, state.box, state.tilt)
        r, d, s = pairs.geometry(state.x, state.rad, state.box, state.tilt)
        kern = _contact_statistics_par if threaded(pairs.n_pairs, MIN_PAIRS) else \
            contact_statistics
        mask, area, energy, vtr, vxy = kern(r, d, s, pairs.pi, pairs.pj, state.rad, consts.f0)
        ci, cj = pairs.pi[mask], pairs.pj[mask]
        _, z, rf = rattler_analysis(n, ci, cj, dim)
        mean_a = float(area[mask].mean()) if mask.any() else 0.0
    else:
        energy = vtr = vxy = 0.0
        z, rf, mean_a = 0.0, 1.0 if n else 0.0, 0.0
    vols = volume_of(state.rad, dim)
    mean_r = float(state.rad.mean()) if n else 0.0
    return {
        "t": float(state.t),
        "t_star": float(t_star),
        "N": n,
        "mean_R": mean_r,
        "mean_R_over_R_in": mean_r / consts.r_in,
        "mean_A": mean_a,
        "z": float(z),
        "rattler_fraction": float(rf),
        "energy": float(energy),
        "pressure": float(vtr / (dim * vbox)),
        "shear_stress": float(vxy / vbox),
        "phi": float(vols.sum() / vbox),
        "total_gas": float(state.vol.sum()),
    }


SERIES_COLUMNS = ["t", "t_star", "N", "mean_R", "mean_R_over_R_in", "mean_A", "z",
                  "rattler_fraction", "energy", "pressure", "shear_stress", "phi", "total_gas"]


def radius_pdf(radii: np.ndarray, bins: int = 40, r_max: float = 3.0) -> dict:
    """PDF of R/<R> on [0, r_max] with ``bins`` bins: {"edges", "density"} (integrates to the
    fraction of bubbles below r_max)."""
    radii = np.asarray(radii, dtype=np.float64)
    if radii.size == 0:
        edges = np.linspace(0.0, r_max, bins + 1)
        return {"edges": edges.tolist(), "density": [0.0] * bins}
    u = radii / radii.mean()
    hist, edges = np.histogram(u, bins=bins, range=(0.0, r_max))
    density = hist / (radii.size * np.diff(edges))
    return {"edges": edges.tolist(), "density": density.tolist()}
