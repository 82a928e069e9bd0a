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

from ..laws import contact_area, harmonic_energy, harmonic_force, overlap
from ..neighbors import _image_pairs, _pair_geometry_range
from ..parallel import MIN_PAIRS, PAIR_BLOCK, n_blocks, owner_count, threaded, threads
from .base import Effect, Evaluation

STRIP = 512  # pairs per strip of the pair passes (their buffers stay in the L1 cache)


@njit(cache=True, inline="always")
def _push(out, i, j, jhi, xi, dq, sq, c, rx, ry, rz, dim):
    """Add the scaled pair force of pair (i, j) (overlap xi, centre distance dq, contact
    distance sq, r_ij = (rx, ry, rz)) to out: -F on i, +F on j if ``jhi`` is None or
    ``j < jhi`` (a threaded scatter's owner: the other owners' j get it as incoming terms,
    :func:`_incoming_vectors`). None compiles without the test (the serial kernels: with it
    they measured 2-10% slower). Coincident centres (d = 0) are pushed apart along +x.
    Inlined into both pair loops."""
    if dq > 1e-14 * sq:
        g = harmonic_force(xi, c) / dq
        # components written out: a loop over dim measured 1.5x slower in 2D
        gx = g * rx
        gy = g * ry
        out[i, 0] -= gx
        out[i, 1] -= gy
        if jhi is None or j < jhi:
            out[j, 0] += gx
            out[j, 1] += gy
        if dim == 3:
            gz = g * rz
            out[i, 2] -= gz
            if jhi is None or j < jhi:
                out[j, 2] += gz
    else:
        out[i, 0] -= harmonic_force(xi, c)
        if jhi is None or j < jhi:
            out[j, 0] += harmonic_force(xi, c)


@njit(cache=True)
def _elastic_range(r, d, s, pi, pj, c, f0, out, lo, hi, jhi):
    """Pairs [lo, hi) of :func:`scaled_elastic_forces`: adds their scaled forces to out (to
    a pair's j only if ``jhi`` is None or ``j < jhi``, an unsigned bound), returns their
    energy (a running sum in pair order)."""
    dim = out.shape[1]
    energy = 0.0
    for q in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        i = np.uint64(pi[q])  # (the bubble indices too: 1.05-1.18x faster, 2D and 3D)
        j = np.uint64(pj[q])
        dq = d[q]
        sq = s[q]
        xi = overlap(dq, sq)
        energy += harmonic_energy(xi, sq, f0)
        _push(out, i, j, jhi, xi, dq, sq, c, r[q, 0], r[q, 1], r[q, 2] if dim == 3 else 0.0,
              dim)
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
                                 min(p, (b + 1) * PAIR_BLOCK), None)
    return energy


@njit(cache=True)
def _fused_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, out, lo, hi, jhi):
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
        _push(out, i, j, jhi, xi, dq, sq, c, rx, ry, rz, dim)
    return energy


@njit(cache=True, inline="always")
def _box_terms(box, tilt, dim):
    """(lx, ly, lz, tilt * ly) of the pair kernels' image offsets (lz = 1 in 2D)."""
    ly = box[1]
    return box[0], ly, (box[2] if dim == 3 else 1.0), tilt * ly


@njit(cache=True, inline="always")
def _strip_touching(db, sb, kb, count):
    """List into ``kb`` the strip's pairs that may touch (``not d >= s``, or a distance that
    is not finite), without a branch; returns how many."""
    nc = 0
    for k in range(np.uint64(0), count):
        kb[nc] = k
        nc += np.int64(not (db[k] >= sb[k] and db[k] < math.inf))
    return nc


@njit(cache=True)
def _fused_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, out, lo, hi, jhi, rb, db, sb, kb,
                  e0=0.0):
    """:func:`_fused_range` over pairs [lo, hi), the same values, in strips of
    :data:`STRIP` pairs. The pair list's geometry loop writes a strip's r, d, s into
    ``rb, db, sb`` (STRIP long: they stay in the L1 cache), a second loop lists its touching
    pairs into ``kb`` (:func:`_strip_touching`), a third scatters their forces. No loop
    vectorises (the geometry's reads are gathers; where LLVM is told that no arrays alias it
    emits gather instructions, measured 1.8-2.7x slower here, docs/benchmarks.md); the
    strips gain by keeping the geometry in the L1 cache and by scattering the touching pairs
    only, listed without an unpredictable branch. Measured 1.0-1.7x faster than
    :func:`_fused_range` and than the two whole passes with stored geometry (2D and 3D,
    N = 10^4 to 10^6, docs/benchmarks.md). The energy is one running sum over [lo, hi), as
    there, continued from ``e0``; returned with the count of the last strip's touching pairs
    (still listed in ``kb``)."""
    dim = out.shape[1]
    energy = e0
    nc = 0
    for a in range(np.uint64(lo), np.uint64(hi), np.uint64(STRIP)):
        b = min(np.uint64(hi), a + np.uint64(STRIP))
        # the strip's geometry: the pair list's own loop, written into the strip's buffers
        _pair_geometry_range(x, rad, pi, pj, m, img, box, tilt, rb, db, sb, a, b, a)
        # the touching pairs of the strip, listed without a branch. A pair apart at a finite
        # distance adds exactly +0.0 or -0.0 to a force and +0.0 to the energy, which leaves
        # a sum's bits as they are (the sums start at +0.0 and never become -0.0); a pair at
        # a NaN or infinite distance stays in, so that its NaN propagates as before
        nc = _strip_touching(db, sb, kb, b - a)
        # their forces, in pair order
        for t in range(nc):
            k = kb[t]
            q = a + k
            i = np.uint64(pi[q])
            j = np.uint64(pj[q])
            dq = db[k]
            sq = sb[k]
            xi = overlap(dq, sq)
            energy += harmonic_energy(xi, sq, f0)
            _push(out, i, j, jhi, xi, dq, sq, c, rb[k, 0], rb[k, 1],
                  rb[k, 2] if dim == 3 else 0.0, dim)
    return energy, nc


@njit(cache=True)
def _strip_buffers(dim):
    return (np.empty((STRIP, dim)), np.empty(STRIP), np.empty(STRIP),
            np.empty(STRIP, np.uint64))


@njit(cache=True)
def fused_elastic_forces(x, rad, pi, pj, m, box, tilt, f0, drag, out, img=None):
    """:func:`scaled_elastic_forces` of the pair geometry of ``x`` without storing it (one
    pass over the pairs, in strips (:func:`_fused_strips`), instead of two, and no r, d, s
    arrays to write and read back: 40 bytes per pair in 3D); the same bits. :class:`Elastic`
    uses it when no other effect of the stage reads the geometry."""
    c = f0 / drag
    p = pi.shape[0]
    dim = x.shape[1]
    rb, db, sb, kb = _strip_buffers(dim)
    imgs = _image_pairs(m) if img is None else img
    energy = 0.0
    for b in range((p + PAIR_BLOCK - 1) // PAIR_BLOCK):
        # the argument types of the film pass's call (unsigned bounds, the energy from
        # +0.0), so that one compiled strip kernel serves both
        energy += _fused_strips(x, rad, pi, pj, m, imgs, box, tilt, c, f0, out,
                                np.uint64(b * PAIR_BLOCK), np.uint64(min(p, (b + 1) * PAIR_BLOCK)),
                                None, rb, db, sb, kb, 0.0)[0]
    return energy


@njit(cache=True)
def _elastic_film_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film, out, dv, lo, hi, jhi,
                         rb, db, sb, kb, e0=0.0):
    """:func:`_fused_strips` over pairs [lo, hi) with the film fluxes of each strip's
    touching pairs added to ``dv`` after its forces (to a pair's j only if ``jhi`` is None
    or ``j < jhi``, as the forces), in pair order: the additions of
    :func:`foamlab.engine.effects.gas_film.film_rates` (a pair that touches with a radius at
    or below zero, or at an infinite distance, adds no flux, as the film pass skips it).
    Returns the running energy over [lo, hi), continued from ``e0``."""
    dim = out.shape[1]
    e = e0
    for a in range(np.uint64(lo), np.uint64(hi), np.uint64(STRIP)):
        b = min(np.uint64(hi), a + np.uint64(STRIP))
        # one strip's forces, the running energy continued; its touching pairs stay listed
        # in kb, and their film fluxes follow, in pair order
        e, nc = _fused_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, out, a, b, jhi,
                              rb, db, sb, kb, e)
        for t in range(nc):
            k = kb[t]
            i = np.uint64(pi[a + k])
            j = np.uint64(pj[a + k])
            ri = rad[i]
            rj = rad[j]
            if db[k] >= sb[k] or ri <= 0.0 or rj <= 0.0:
                continue
            flux = k_film * contact_area(db[k], ri, rj, dim) * (1.0 / rj - 1.0 / ri)
            dv[i] += flux
            if jhi is None or j < jhi:
                dv[j] -= flux
    return e


@njit(cache=True)
def fused_elastic_film(x, rad, pi, pj, m, box, tilt, f0, drag, k_film, out, dv, img=None):
    """:func:`fused_elastic_forces` and the film fluxes of
    :func:`foamlab.engine.effects.gas_film.film_rates` in one pass over the pairs: each strip's
    geometry is computed once into the L1 buffers, its touching pairs listed, their forces
    scattered into ``out`` and then their fluxes into ``dv`` (:func:`_elastic_film_strips`).
    The same additions in the same order as the two effects' own passes, so the same bits.
    Measured 1.21-1.57x the three passes it replaces (stored geometry, elastic, film; 2D and
    3D, N = 10^4 to 10^6, docs/benchmarks.md). Returns the elastic energy."""
    c = f0 / drag
    p = pi.shape[0]
    rb, db, sb, kb = _strip_buffers(x.shape[1])
    imgs = _image_pairs(m) if img is None else img
    energy = 0.0
    for blk in range((p + PAIR_BLOCK - 1) // PAIR_BLOCK):
        energy += _elastic_film_strips(x, rad, pi, pj, m, imgs, box, tilt, c, f0, k_film, out, dv,
                                       blk * PAIR_BLOCK, min(p, (blk + 1) * PAIR_BLOCK), None,
                                       rb, db, sb, kb)
    return energy


# a stage of elastic and gas_film alone takes fused_elastic_film, on threads over the owner
# blocks (False: the three passes, stored geometry, elastic, film; the same bits)
FUSE_FILM = True
FUSE_MIN_PAIRS = 50_000  # pair lists from which the one-thread elastic pass is fused


@njit(cache=True)
def _fused_incoming(x, rad, pi, pj, m, lx, ly, lz, sh, c, recv, estart, xin, out, lo, hi,
                    k_film=0.0, dv=None):
    """Receivers [lo, hi) of an owner block (bubbles that are the j of a cross pair, whose i
    an earlier owner holds): compute each of their cross pairs' scaled force (the pair
    geometry in registers, the expressions of :func:`_fused_range`) and add it, in pair
    order, before the owner's own pairs: the serial scatter's sequence of additions, so its
    bits. Only positions and radii are read, and only the owner's bubbles written, so no
    pass before it is needed. The geometry lines are those of :func:`_fused_range`, written
    out again on purpose: the same lines in an inlined helper returning them as a tuple made
    the passes 3-4x slower (2D and 3D, N = 10^5, measured). With ``dv`` (not None) the
    receivers' film fluxes too, subtracted in pair order (the additions of
    :func:`foamlab.engine.effects.gas_film._film_incoming`)."""
    dim = x.shape[1]
    for r in range(np.uint64(lo), np.uint64(hi)):
        k = np.uint64(recv[r])
        ax = out[k, 0]
        ay = out[k, 1]
        az = out[k, 2] if dim == 3 else 0.0
        v = dv[k] if dv is not None else 0.0
        for e in range(np.uint64(estart[r]), np.uint64(estart[r + 1])):
            q = xin[e]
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
            if dq > 1e-14 * sq:
                g = harmonic_force(xi, c) / dq
                ax += g * rx
                ay += g * ry
                if dim == 3:
                    az += g * rz
            else:  # coincident centres: pushed apart along +x
                ax += harmonic_force(xi, c)
            if dv is not None:
                ri = rad[i]
                rj = rad[k]
                if not (dq >= sq or ri <= 0.0 or rj <= 0.0):
                    v -= k_film * contact_area(dq, ri, rj, dim) * (1.0 / rj - 1.0 / ri)
        out[k, 0] = ax
        out[k, 1] = ay
        if dim == 3:
            out[k, 2] = az
        if dv is not None:
            dv[k] = v


@njit(cache=True)
def _stitch(eblk, head, qq, sb):
    """The energy of a threaded scatter: the running sum of the sum block in which an owner
    starts is continued by the pairs that owner computed before its first block (its head,
    one value a pair), then the block sums are added in block order (the serial kernels'
    sum, bit for bit)."""
    for o in range(1, qq.shape[0] - 1):
        b = sb[o] - 1
        for h in range(sb[o] * PAIR_BLOCK - qq[o]):
            eblk[b] += head[o, h]
    energy = 0.0
    for b in range(eblk.shape[0]):
        energy += eblk[b]
    return energy


@njit(parallel=True, cache=True)
def _fused_owned(x, rad, pi, pj, m, img, box, tilt, c, f0, bb, qq, sb, rstart, recv, estart,
                 xin, eblk, head, out, runs):
    """The threaded pass of :func:`fused_elastic_threaded`, one parallel region: every owner
    block adds its receivers' incoming forces, then scatters its own pairs, each sum block's
    energy into eblk (the owner's head pairs one by one into head); the pairs of its run
    without cross pairs (``runs``, :func:`_clean_runs`) without the test of j against its
    bound, the one running sum continued across (the same bits)."""
    p = pi.shape[0]
    dim = x.shape[1]
    lx, ly, lz, sh = _box_terms(box, tilt, dim)
    for o in prange(bb.shape[0] - 1):
        _fused_incoming(x, rad, pi, pj, m, lx, ly, lz, sh, c, recv, estart, xin, out,
                        rstart[o], rstart[o + 1])
        jhi = bb[o + 1]
        qa = qq[o]
        qb = qq[o + 1]
        q0 = sb[o] * PAIR_BLOCK
        for q in range(qa, q0):
            head[o, q - qa] = _fused_range(x, rad, pi, pj, m, lx, ly, lz, sh, c, f0, out,
                                           q, q + 1, jhi)
        rbuf, dbuf, sbuf, kbuf = _strip_buffers(dim)  # each owner its own
        for b in range(sb[o], sb[o + 1]):
            lo = max(b * PAIR_BLOCK, q0)
            hi = min(p, (b + 1) * PAIR_BLOCK, qb)
            c1 = min(max(runs[o, 0], lo), hi)  # [c1, c2): no cross pair, no test
            c2 = min(max(runs[o, 1], c1), hi)
            e = _fused_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, out, lo, c1, jhi, rbuf,
                              dbuf, sbuf, kbuf)[0]
            e = _fused_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, out, c1, c2, None, rbuf,
                              dbuf, sbuf, kbuf, e)[0]
            eblk[b] = _fused_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, out, c2, hi, jhi,
                                    rbuf, dbuf, sbuf, kbuf, e)[0]


@njit(parallel=True, cache=True)
def _fused_film_owned(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film, bb, qq, sb, rstart,
                      recv, estart, xin, eblk, head, out, dv, runs):
    """:func:`_fused_owned` with the film fluxes (:func:`fused_elastic_film` on threads):
    every owner block adds its receivers' incoming forces and fluxes, then its own pairs'
    forces and fluxes strip by strip (:func:`_elastic_film_strips`), in one parallel
    region; its run without cross pairs without the bound test, as there."""
    p = pi.shape[0]
    dim = x.shape[1]
    lx, ly, lz, sh = _box_terms(box, tilt, dim)
    for o in prange(bb.shape[0] - 1):
        _fused_incoming(x, rad, pi, pj, m, lx, ly, lz, sh, c, recv, estart, xin, out,
                        rstart[o], rstart[o + 1], k_film, dv)
        jhi = np.uint64(bb[o + 1])
        qa = qq[o]
        qb = qq[o + 1]
        q0 = sb[o] * PAIR_BLOCK
        rbuf, dbuf, sbuf, kbuf = _strip_buffers(dim)  # each owner its own
        for q in range(qa, q0):
            head[o, q - qa] = _elastic_film_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film,
                                                   out, dv, q, q + 1, jhi, rbuf, dbuf, sbuf,
                                                   kbuf)
        for b in range(sb[o], sb[o + 1]):
            lo = max(b * PAIR_BLOCK, q0)
            hi = min(p, (b + 1) * PAIR_BLOCK, qb)
            c1 = min(max(runs[o, 0], lo), hi)  # [c1, c2): no cross pair, no test
            c2 = min(max(runs[o, 1], c1), hi)
            e = _elastic_film_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film, out, dv,
                                     lo, c1, jhi, rbuf, dbuf, sbuf, kbuf)
            e = _elastic_film_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film, out, dv,
                                     c1, c2, None, rbuf, dbuf, sbuf, kbuf, e)
            eblk[b] = _elastic_film_strips(x, rad, pi, pj, m, img, box, tilt, c, f0, k_film, out,
                                           dv, c2, hi, jhi, rbuf, dbuf, sbuf, kbuf, e)


def fused_elastic_film_threaded(x, rad, pairs, box, tilt, f0, drag, k_film, out, dv):
    """:func:`fused_elastic_film` on threads (owner blocks, as
    :func:`fused_elastic_threaded`), the same bits: one parallel region for the forces and
    the film fluxes instead of three (the pair geometry, the forces, the fluxes)."""
    own = _owners(pairs, out.shape[0])
    if own is None:
        return fused_elastic_film(x, rad, pairs.pi, pairs.pj, pairs.m, box, tilt, f0, drag,
                                  k_film, out, dv, pairs.images)
    (bb, qq, sb, rstart, recv, estart, xin), head, eblk, runs = own
    _fused_film_owned(x, rad, pairs.pi, pairs.pj, pairs.m, pairs.images, box, tilt, f0 / drag,
                      f0, k_film, bb, qq, sb, rstart, recv, estart, xin, eblk, head, out, dv,
                      runs)
    return _stitch(eblk, head, qq, sb)


def _fused_elastic_film_pairs(x, rad, pairs, box, tilt, f0, drag, k_film, out, dv):
    """:func:`fused_elastic_film` with the pair list as one argument (as the threaded one)."""
    return fused_elastic_film(x, rad, pairs.pi, pairs.pj, pairs.m, box, tilt, f0, drag, k_film,
                              out, dv, pairs.images)


def _owners(pairs, n):
    """(partition, head buffer, eblk, runs) of a threaded scatter over ``pairs``, or None
    (the serial kernel then serves: the same bits); ``runs``: :func:`_clean_runs`. Built once
    per partition and kept with the list (the buffers are overwritten by every pass)."""
    p = pairs.n_pairs
    part = pairs.owners(n, owner_count(p, threads()))
    if part is None or part[0].shape[0] < 3:
        return None
    kept = pairs._scatter
    if kept is not None and kept[0] is part:
        return kept
    qq, sb, xin = part[1], part[2], part[6]
    head = np.empty((qq.shape[0] - 1, max(1, int((sb[:-1] * PAIR_BLOCK - qq[:-1]).max()))))
    pairs._scatter = (part, head, np.empty(n_blocks(p, PAIR_BLOCK)), _clean_runs(qq, xin))
    return pairs._scatter


def _clean_runs(qq, xin):
    """Per owner o, [c1, c2): its longest run of pairs without a cross pair (xin lists the
    cross pairs). The owner's pass adds those pairs without testing j against its bound;
    the test stays on the rest (with periodic images owner 0's first bubbles have cross
    pairs too, with the last owner's)."""
    nown = qq.shape[0] - 1
    runs = np.empty((nown, 2), np.int64)
    xs = np.sort(xin.astype(np.int64))
    for o in range(nown):
        a, b = int(qq[o]), int(qq[o + 1])
        own = xs[np.searchsorted(xs, a):np.searchsorted(xs, b)]
        starts = np.concatenate(([a], own + 1))
        ends = np.concatenate((own, [b]))
        k = int(np.argmax(ends - starts))
        runs[o] = starts[k], max(starts[k], ends[k])
    return runs


def fused_elastic_threaded(x, rad, pairs, box, tilt, f0, drag, out):
    """:func:`fused_elastic_forces` on threads, the same bits. The pair list is cut into
    owner blocks (:meth:`foamlab.engine.neighbors.PairList.owners`), each scattering its
    pairs into its own bubbles. A pair whose j another owner holds (a "cross" pair: a few
    per cent of the pairs once the bubbles are sorted by cell) is computed twice: by the
    owner of j, which adds it before its own pairs (the order the serial scatter adds them
    in), and by the owner of i, in its own pairs."""
    own = _owners(pairs, out.shape[0])
    if own is None:
        return fused_elastic_forces(x, rad, pairs.pi, pairs.pj, pairs.m, box, tilt, f0, drag,
                                    out, pairs.images)
    (bb, qq, sb, rstart, recv, estart, xin), head, eblk, runs = own
    _fused_owned(x, rad, pairs.pi, pairs.pj, pairs.m, pairs.images, box, tilt, f0 / drag, f0,
                 bb, qq, sb, rstart, recv, estart, xin, eblk, head, out, runs)
    return _stitch(eblk, head, qq, sb)


@njit(cache=True)
def _incoming_stored(r, d, s, c, recv, estart, xin, out, lo, hi):
    """:func:`_fused_incoming` from the stored pair geometry."""
    dim = out.shape[1]
    for e0 in range(np.uint64(lo), np.uint64(hi)):
        k = np.uint64(recv[e0])
        ax = out[k, 0]
        ay = out[k, 1]
        az = out[k, 2] if dim == 3 else 0.0
        for e in range(np.uint64(estart[e0]), np.uint64(estart[e0 + 1])):
            q = np.uint64(xin[e])
            dq = d[q]
            sq = s[q]
            if dq > 1e-14 * sq:
                g = harmonic_force(overlap(dq, sq), c) / dq
                ax += g * r[q, 0]
                ay += g * r[q, 1]
                if dim == 3:
                    az += g * r[q, 2]
            else:  # coincident centres: pushed apart along +x
                ax += harmonic_force(overlap(dq, sq), c)
        out[k, 0] = ax
        out[k, 1] = ay
        if dim == 3:
            out[k, 2] = az


@njit(parallel=True, cache=True)
def _elastic_owned(r, d, s, pi, pj, c, f0, bb, qq, sb, rstart, recv, estart, xin, eblk, head,
                   out):
    """:func:`_fused_owned` on the stored pair geometry."""
    p = pi.shape[0]
    for o in prange(bb.shape[0] - 1):
        _incoming_stored(r, d, s, c, recv, estart, xin, out, rstart[o], rstart[o + 1])
        jhi = bb[o + 1]
        qa = qq[o]
        qb = qq[o + 1]
        q0 = sb[o] * PAIR_BLOCK
        for q in range(qa, q0):
            head[o, q - qa] = _elastic_range(r, d, s, pi, pj, c, f0, out, q, q + 1,
                                             np.uint64(jhi))
        for b in range(sb[o], sb[o + 1]):
            eblk[b] = _elastic_range(r, d, s, pi, pj, c, f0, out, max(b * PAIR_BLOCK, q0),
                                     min(p, (b + 1) * PAIR_BLOCK, qb), np.uint64(jhi))


def elastic_forces_auto(r, d, s, pairs, f0, drag, out):
    """:func:`scaled_elastic_forces`, threaded for large pair lists (the same result, as
    :func:`fused_elastic_threaded`)."""
    p = pairs.n_pairs
    own = _owners(pairs, out.shape[0]) if threaded(p, MIN_PAIRS) else None
    if own is None:
        return scaled_elastic_forces(r, d, s, pairs.pi, pairs.pj, f0, drag, out)
    (bb, qq, sb, rstart, recv, estart, xin), head, eblk, _ = own
    _elastic_owned(r, d, s, pairs.pi, pairs.pj, f0 / drag, f0, bb, qq, sb, rstart, recv, estart,
                   xin, eblk, head, out)
    return _stitch(eblk, head, qq, sb)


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
        if ev.film_k is not None and ev._geom is None and FUSE_FILM:
            fused = fused_elastic_film_threaded if threaded(p, MIN_PAIRS) else \
                _fused_elastic_film_pairs
            ev.energy = fused(ev.x, ev.rad, pl, np.asarray(ev.box, dtype=np.float64),
                              float(ev.tilt), self.consts.f0, drag, float(ev.film_k), out,
                              ev.film_dv)
            ev.film_done = True
            return
        if ev.sole_pair_user and ev._geom is None:
            if threaded(p, MIN_PAIRS):
                ev.energy = fused_elastic_threaded(ev.x, ev.rad, pl,
                                                   np.asarray(ev.box, dtype=np.float64),
                                                   float(ev.tilt), self.consts.f0, drag, out)
                return
            if p >= FUSE_MIN_PAIRS:
                ev.energy = fused_elastic_forces(ev.x, ev.rad, pl.pi, pl.pj, pl.m,
                                                 np.asarray(ev.box, dtype=np.float64),
                                                 float(ev.tilt), self.consts.f0, drag, out,
                                                 pl.images)
                return
        r, d, s = ev.geometry()
        ev.energy = elastic_forces_auto(r, d, s, pl, self.consts.f0, drag, out)
