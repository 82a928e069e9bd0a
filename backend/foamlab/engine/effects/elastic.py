"""Elastic effect: Durian's harmonic overlap repulsion with overdamped drag.

Pair law (docs/model.md §1, Durian PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
``U_ij = (F0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``; force on i along ``-n`` of magnitude
``f = F0 (1 - d/s)`` (:mod:`foamlab.engine.laws`). Overdamped motion
``mu0 dx_i/dt = sum_j F_ij``: the stage's dynamics applies the drag.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..laws import harmonic_energy, harmonic_force, overlap
from ..parallel import GATHER_BLOCK, MIN_PAIRS, PAIR_BLOCK, n_blocks, threaded
from .base import Effect, Evaluation


@njit(cache=True, inline="always")
def _push(out, i, j, xi, dq, sq, c, rx, ry, rz, dim):
    """Add the scaled pair force of pair (i, j) (overlap xi, centre distance dq, contact
    distance sq, r_ij = (rx, ry, rz)) to out: -F on i, +F on j. Coincident centres
    (d = 0) are pushed apart along +x. Inlined into both pair loops."""
    if dq > 1e-14 * sq:
        g = harmonic_force(xi, c) / dq
        # components written out: a loop over dim measured 1.5x slower in 2D
        gx = g * rx
        gy = g * ry
        out[i, 0] -= gx
        out[i, 1] -= gy
        out[j, 0] += gx
        out[j, 1] += gy
        if dim == 3:
            gz = g * rz
            out[i, 2] -= gz
            out[j, 2] += gz
    else:
        out[i, 0] -= harmonic_force(xi, c)
        out[j, 0] += harmonic_force(xi, c)


@njit(cache=True)
def _elastic_range(r, d, s, pi, pj, c, f0, out, lo, hi):
    """Pairs [lo, hi) of :func:`scaled_elastic_forces`: adds their scaled forces to out,
    returns their energy (a running sum in pair order)."""
    dim = out.shape[1]
    energy = 0.0
    for q in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        i = np.uint64(pi[q])  # (the bubble indices too: 1.05-1.18x faster, 2D and 3D)
        j = np.uint64(pj[q])
        dq = d[q]
        sq = s[q]
        xi = overlap(dq, sq)
        energy += harmonic_energy(xi, sq, f0)
        _push(out, i, j, xi, dq, sq, c, r[q, 0], r[q, 1], r[q, 2] if dim == 3 else 0.0, dim)
    return energy


@njit(cache=True)
def scaled_elastic_forces(r, d, s, pi, pj, f0, drag, out):
    """Add ``F_i / drag`` to out [n, dim] for every listed pair (r_ij [p, dim], d [p],
    s = R_i + R_j [p]); return the total elastic energy (of the forces F, not scaled).

    ``drag = mu0`` gives the overdamped velocities: the division is folded into the force
    constant ``F0/drag`` once per call, so the mobility costs no pass of its own, and the
    trajectories keep their bits (dividing the summed forces instead changes the last bit of a
    velocity, and a coarsening run amplifies it into another history: 10% apart in z and N at
    t* = 20 for 300 bubbles, measured). Branch-free over the listed pairs (a pair out of contact
    contributes exactly 0, :func:`foamlab.engine.laws.overlap`). Coincident centres (d = 0) are
    pushed apart along +x (a deterministic choice). The energy is summed in blocks of
    PAIR_BLOCK pairs, the block sums in order (:mod:`foamlab.engine.parallel`); on one block
    that is the plain running sum. The blocks' loop index is unsigned: with a signed one numba
    tests every index for wraparound, which measured 1.1-1.35x slower than the single loop
    over ``range(p)`` before the blocks (2D and 3D, N = 3000 and 10^4).
    """
    c = f0 / drag
    p = pi.shape[0]
    energy = 0.0
    for b in range((p + PAIR_BLOCK - 1) // PAIR_BLOCK):
        energy += _elastic_range(r, d, s, pi, pj, c, f0, out, b * PAIR_BLOCK,
                                 min(p, (b + 1) * PAIR_BLOCK))
    return energy


@njit(cache=True)
def _fused_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, out, lo, hi):
    """Pairs [lo, hi) of :func:`fused_elastic_forces`: :func:`_elastic_range` on the pair
    geometry of :func:`foamlab.engine.neighbors.pair_geometry`, computed here in registers
    (the same expressions, so the same bits)."""
    dim = out.shape[1]
    energy = 0.0
    for q in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        i = pi[q]
        j = pj[q]
        rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
        ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
        if dim == 3:
            rz = x[j, 2] - x[i, 2] + m[q, 2] * lz
            dq = math.sqrt(rx * rx + ry * ry + rz * rz)
        else:
            rz = 0.0
            dq = math.sqrt(rx * rx + ry * ry)
        sq = rad[i] + rad[j]
        xi = overlap(dq, sq)
        energy += harmonic_energy(xi, sq, f0)
        _push(out, i, j, xi, dq, sq, c, rx, ry, rz, dim)
    return energy


@njit(cache=True)
def fused_elastic_forces(x, rad, pi, pj, m, box, tilt, f0, drag, out):
    """:func:`scaled_elastic_forces` of the pair geometry of ``x`` without storing it (one
    pass over the pairs instead of two, and no r, d, s arrays to write and read back: 40
    bytes per pair in 3D); the same bits. Measured 1.03-1.2x faster than the two passes at
    2.6e5 pairs and 1.25-1.5x from 5e5 on, where those arrays leave the caches, and 2-15%
    slower below 2e5 (docs/benchmarks.md), so :class:`Elastic` uses it from
    :data:`FUSE_MIN_PAIRS` when no other effect of the stage reads the geometry."""
    c = f0 / drag
    p = pi.shape[0]
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    lz = box[2] if dim == 3 else 1.0
    sh = tilt * ly
    energy = 0.0
    for b in range((p + PAIR_BLOCK - 1) // PAIR_BLOCK):
        energy += _fused_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, out, b * PAIR_BLOCK,
                               min(p, (b + 1) * PAIR_BLOCK))
    return energy


FUSE_MIN_PAIRS = 250_000  # pair lists from which the one-thread elastic pass is fused


@njit(cache=True)
def _fused_terms_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, t, lo, hi):
    """Pairs [lo, hi) of :func:`_fused_pair_terms`: the pair geometry in registers (the
    expressions of :func:`_fused_range`), the scaled pair force vector ``g r_ij`` stored in
    t[q] (coincident centres: ``t[q, 0]`` the force along +x and ``t[q, 1]`` NaN); returns
    the block's energy, a running sum in pair order. The geometry lines are those of
    :func:`_fused_range`, written out again on purpose: the same lines in an inlined helper
    returning them as a tuple made both passes 3-4x slower (2D and 3D, N = 10^5, measured)."""
    dim = x.shape[1]
    energy = 0.0
    for q in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        i = pi[q]
        j = pj[q]
        rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
        ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
        if dim == 3:
            rz = x[j, 2] - x[i, 2] + m[q, 2] * lz
            dq = math.sqrt(rx * rx + ry * ry + rz * rz)
        else:
            rz = 0.0
            dq = math.sqrt(rx * rx + ry * ry)
        sq = rad[i] + rad[j]
        xi = overlap(dq, sq)
        energy += harmonic_energy(xi, sq, f0)
        if dq > 1e-14 * sq:
            g = harmonic_force(xi, c) / dq
            t[q, 0] = g * rx
            t[q, 1] = g * ry
            if dim == 3:
                t[q, 2] = g * rz
        else:
            t[q, 0] = harmonic_force(xi, c)
            t[q, 1] = np.nan
    return energy


@njit(parallel=True, cache=True)
def _fused_pair_terms(x, rad, pi, pj, m, box, tilt, c, f0, t, eblk):
    """Threaded pair pass of :func:`fused_elastic_threaded`: every pair's scaled force vector
    in t [p, dim], the energy of each block of PAIR_BLOCK pairs in eblk."""
    p = pi.shape[0]
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    lz = box[2] if dim == 3 else 1.0
    sh = tilt * ly
    for b in prange(eblk.shape[0]):
        eblk[b] = _fused_terms_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, t,
                                     b * PAIR_BLOCK, min(p, (b + 1) * PAIR_BLOCK))


@njit(cache=True)
def _vector_gather_range(t, start, inc, out, lo, hi):
    """Bubbles [lo, hi) of :func:`_vector_gather`: as :func:`_elastic_gather_range`, from the
    stored force vectors (``a - b`` written ``a + (-1) b``: the same number)."""
    dim = out.shape[1]
    for i in range(np.uint64(lo), np.uint64(hi)):
        ax = out[i, 0]
        ay = out[i, 1]
        az = out[i, 2] if dim == 3 else 0.0
        for k in range(np.uint64(start[i]), np.uint64(start[i + 1])):
            e = inc[k]
            q = np.uint64(e >> 1)
            sg = 1.0 if e & 1 else -1.0
            ty = t[q, 1]
            ax += sg * t[q, 0]
            if ty == ty:
                ay += sg * ty
                if dim == 3:
                    az += sg * t[q, 2]
        out[i, 0] = ax
        out[i, 1] = ay
        if dim == 3:
            out[i, 2] = az


@njit(parallel=True, cache=True)
def _vector_gather(t, start, inc, out):
    """Threaded per-bubble pass: add each pair's stored force vector to its two bubbles in
    pair-list order (the scatter's order, so its bits), in blocks of GATHER_BLOCK bubbles."""
    n = out.shape[0]
    for b in prange((n + GATHER_BLOCK - 1) // GATHER_BLOCK):
        _vector_gather_range(t, start, inc, out, b * GATHER_BLOCK,
                             min(n, (b + 1) * GATHER_BLOCK))


def fused_elastic_threaded(x, rad, pairs, box, tilt, f0, drag, out):
    """:func:`fused_elastic_forces` on threads (the same bits): one threaded pass over the
    pairs computes the geometry in registers and stores each pair's force vector (D values a
    pair instead of the D + 2 of the stored geometry and the pair term), then every bubble
    gathers its pairs' vectors in pair-list order."""
    p = pairs.n_pairs
    dim = x.shape[1]
    t = pairs.scratch(dim)
    eblk = np.empty(n_blocks(p, PAIR_BLOCK))
    _fused_pair_terms(x, rad, pairs.pi, pairs.pj, pairs.m, box, tilt, f0 / drag, f0, t, eblk)
    start, inc = pairs.incidence(out.shape[0])
    _vector_gather(t, start, inc, out)
    energy = 0.0
    for e in eblk:
        energy += float(e)
    return energy


@njit(parallel=True, cache=True)
def _elastic_pair_terms(d, s, f0, c, g, eblk):
    """Threaded pair pass: g[q] = F0/drag (1 - d/s) / d (NaN for coincident centres), the
    energy of each block of PAIR_BLOCK pairs in eblk."""
    p = d.shape[0]
    for b in prange(eblk.shape[0]):
        eb = 0.0
        for q in range(b * PAIR_BLOCK, min(p, (b + 1) * PAIR_BLOCK)):
            dq = d[q]
            sq = s[q]
            xi = overlap(dq, sq)
            eb += harmonic_energy(xi, sq, f0)
            if dq > 1e-14 * sq:
                g[q] = harmonic_force(xi, c) / dq
            else:
                g[q] = np.nan
        eblk[b] = eb


@njit(cache=True)
def _elastic_gather_range(r, d, s, g, start, inc, c, out, lo, hi):
    """Bubbles [lo, hi) of :func:`_elastic_gather`. Each bubble's sum runs in a register from
    its current value (the serial scatter's sequence of additions, so its bits) and is stored
    once; ``a - b`` is written ``a + (-1) b`` (the same number: negation is exact), which
    removes the unpredictable branch on the pair's side; the index is unsigned (no
    wraparound tests)."""
    dim = out.shape[1]
    for i in range(np.uint64(lo), np.uint64(hi)):
        ax = out[i, 0]
        ay = out[i, 1]
        az = out[i, 2] if dim == 3 else 0.0
        for k in range(np.uint64(start[i]), np.uint64(start[i + 1])):
            e = inc[k]
            q = np.uint64(e >> 1)
            sg = 1.0 if e & 1 else -1.0
            gq = g[q]
            if gq == gq:
                ax += sg * (gq * r[q, 0])
                ay += sg * (gq * r[q, 1])
                if dim == 3:
                    az += sg * (gq * r[q, 2])
            else:  # coincident centres: pushed apart along +x
                ax += sg * harmonic_force(overlap(d[q], s[q]), c)
        out[i, 0] = ax
        out[i, 1] = ay
        if dim == 3:
            out[i, 2] = az


@njit(parallel=True, cache=True)
def _elastic_gather(r, d, s, g, start, inc, c, out):
    """Threaded per-bubble pass: add each pair's force to its two bubbles in pair-list order
    (the order of :func:`scaled_elastic_forces`' scatter, so the same bits), in blocks of
    GATHER_BLOCK bubbles."""
    n = out.shape[0]
    for b in prange((n + GATHER_BLOCK - 1) // GATHER_BLOCK):
        _elastic_gather_range(r, d, s, g, start, inc, c, out, b * GATHER_BLOCK,
                              min(n, (b + 1) * GATHER_BLOCK))


def elastic_forces_auto(r, d, s, pairs, f0, drag, out):
    """:func:`scaled_elastic_forces`, threaded for large pair lists (the same result)."""
    p = pairs.n_pairs
    if not threaded(p, MIN_PAIRS):
        return scaled_elastic_forces(r, d, s, pairs.pi, pairs.pj, f0, drag, out)
    g = pairs.scratch()
    eblk = np.empty(n_blocks(p, PAIR_BLOCK))
    _elastic_pair_terms(d, s, f0, f0 / drag, g, eblk)
    start, inc = pairs.incidence(out.shape[0])
    _elastic_gather(r, d, s, g, start, inc, f0 / drag, out)
    energy = 0.0
    for e in eblk:
        energy += float(e)
    return energy


@njit(cache=True)
def elastic_forces(r, d, s, pi, pj, f0, f):
    """Add the Durian forces ``F_i`` to f [n, dim] (arguments as in
    :func:`scaled_elastic_forces`); return the elastic energy."""
    return scaled_elastic_forces(r, d, s, pi, pj, f0, 1.0, f)


class Elastic(Effect):
    """Harmonic overlap forces; records the elastic energy of the state it sees."""

    name = "elastic"
    description = ("Durian's harmonic overlap repulsion between touching bubbles, with "
                   "overdamped drag mu0")
    adds_forces = True
    needs_pairs = True

    def add_forces(self, ev: Evaluation, out, drag) -> None:
        pl = ev.pairs
        p = pl.n_pairs
        if ev.sole_pair_user and ev._geom is None:
            if threaded(p, MIN_PAIRS):
                ev.energy = fused_elastic_threaded(ev.x, ev.rad, pl,
                                                   np.asarray(ev.box, dtype=np.float64),
                                                   float(ev.tilt), self.consts.f0, drag, out)
                return
            if p >= FUSE_MIN_PAIRS:
                ev.energy = fused_elastic_forces(ev.x, ev.rad, pl.pi, pl.pj, pl.m,
                                                 np.asarray(ev.box, dtype=np.float64),
                                                 float(ev.tilt), self.consts.f0, drag, out)
                return
        r, d, s = ev.geometry()
        ev.energy = elastic_forces_auto(r, d, s, pl, self.consts.f0, drag, out)
