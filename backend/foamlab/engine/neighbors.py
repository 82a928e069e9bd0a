"""Verlet pair list built with a cell list, for any N >= 1 and any periodic (sheared) box.

A :class:`PairList` holds every pair ``i < j`` whose minimum-image distance at build time was
below ``R_i + R_j + skin``, with the integer image vector ``m`` that makes
``r_ij = x_j - x_i + H m`` (``H`` the current box matrix, columns the lattice vectors
``(Lx, 0[, 0])``, ``(tilt*Ly, Ly[, 0])``, ``(0, 0, Lz)``). Between rebuilds the positions are
not wrapped, so ``m`` stays valid while the box deforms affinely (compression, shear).

The list stays valid while no pair can have come into contact unseen. With ``m_i`` the
displacement of bubble i from the affine image ``F x_ref`` of its build position plus its radius
growth, and ``s`` the smallest singular value of the box deformation ``F`` since the build, a
missed contact needs ``2 max_i m_i >= min(skin, s*(2 R_max + skin) - 2 R_max)``: for a fixed box
this is docs/model.md §3's "displacement plus radius growth reaches half the skin". In a
fixed box the list is kept past that while no two bubbles near each other (build positions
within two cells, on a grid of cells at least ``2 R_max + skin`` wide) have ``m_i + m_j``
of the skin, and no ``m_i`` reaches the skin (:func:`_local_shift_ok`).

Cells are laid out in the fractional coordinates of the sheared box, each at least one cutoff
wide (perpendicular width); an axis with fewer than 3 such cells is scanned whole, so small
boxes, N = 1 and bubbles larger than a cell are all handled (JAX-MD's ``partition`` and
HOOMD's neighbour lists were the models).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .errors import DriftedState, NonFiniteState
from .geometry import _wrap_range, wrap_positions
from .parallel import BUBBLE_BLOCK, MIN_BUBBLES, MIN_PAIRS, PAIR_BLOCK, threaded, threads


@njit(cache=True)
def _cell_index(frac, ncell):
    """Cell of fractional coordinate ``frac`` along an axis of ``ncell`` cells, in
    [0, ncell - 1] for any input (NaN included)."""
    v = frac * ncell
    if not v >= 0.0:  # negative or NaN
        return 0
    if v >= ncell - 1:
        return ncell - 1
    return int(v)


@njit(cache=True)
def _cell_of_range(s, ncell, cell_of, lo, hi):
    """cell_of[i] for i in [lo, hi): the (clamped) cell of fractional coordinates s[i]."""
    dim = s.shape[1]
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        cx = _cell_index(s[i, 0], ncell[0])
        cy = _cell_index(s[i, 1], ncell[1])
        c = cx + ncell[0] * cy
        if dim == 3:
            cz = _cell_index(s[i, 2], ncell[2])
            c += ncell[0] * ncell[1] * cz
        cell_of[i] = c


@njit(parallel=True, cache=True)
def _cell_of_par(s, ncell, cell_of):
    n = s.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    for b in prange(nb):
        _cell_of_range(s, ncell, cell_of, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))


@njit(cache=True)
def _counting_sort(cell_of, ntot):
    """(start [ntot + 1], order [n]): the bubbles sorted by cell, by index within a cell."""
    n = cell_of.shape[0]
    start = np.zeros(ntot + 1, np.int64)
    for i in range(n):
        start[cell_of[i] + 1] += 1
    for c in range(ntot):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    return start, order


@njit(parallel=True, cache=True)
def _counting_sort_par(cell_of, ntot, parts):
    """:func:`_counting_sort` on threads, the same result: the bubbles in ``parts``
    contiguous ranges, each counting its bubbles a cell (int32, ``parts`` a cell); a range's
    bubbles of a cell then go after the earlier ranges' (index order within a cell)."""
    n = cell_of.shape[0]
    cnt = np.zeros((parts, ntot), np.int32)
    for k in prange(parts):
        for i in range(k * n // parts, (k + 1) * n // parts):
            cnt[k, cell_of[i]] += 1
    start = np.empty(ntot + 1, np.int64)
    start[0] = 0
    for c in range(ntot):
        w = start[c]
        for k in range(parts):
            v = cnt[k, c]
            cnt[k, c] = w  # (now range k's first place in cell c)
            w += v
        start[c + 1] = w
    order = np.empty(n, np.int64)
    for k in prange(parts):
        for i in range(k * n // parts, (k + 1) * n // parts):
            c = cell_of[i]
            order[cnt[k, c]] = i
            cnt[k, c] += 1
    return start, order


@njit(cache=True)
def _build_cells(s, ncell):
    """Counting sort of particles into cells. s: fractional coords [n, dim] in [0, 1).

    Every cell index is clamped into its range (a coordinate outside [0, 1), or NaN, goes to
    an edge cell), so no input can index out of bounds; :meth:`PairList.build` refuses
    non-finite states before they get here."""
    n, dim = s.shape
    ncz = ncell[2] if dim == 3 else 1
    cell_of = np.empty(n, np.int64)
    _cell_of_range(s, ncell, cell_of, np.int64(0), n)
    start, order = _counting_sort(cell_of, ncell[0] * ncell[1] * ncz)
    return cell_of, start, order


def build_cells(s, ncell):
    """:func:`_build_cells`, the cell assignment and the counting sort on threads for large N
    (the same result)."""
    n, dim = s.shape
    if not threaded(n, MIN_BUBBLES):
        return _build_cells(s, ncell)
    cell_of = np.empty(n, np.int64)
    _cell_of_par(s, ncell, cell_of)
    ncz = int(ncell[2]) if dim == 3 else 1
    ntot = int(ncell[0] * ncell[1]) * ncz
    # ranges: an int32 a cell each, at most 8 bytes a bubble in all
    parts = min(threads(), 2 * n // max(1, ntot))
    if parts > 1:
        start, order = _counting_sort_par(cell_of, ntot, parts)
    else:
        start, order = _counting_sort(cell_of, ntot)
    return cell_of, start, order


@njit(cache=True)
def _first_after(order, lo, hi, i):
    """First position q in [lo, hi) with order[q] > i (order ascending there), or hi."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if order[mid] <= i:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _cell_gaps(si, c, nc, length):
    """Squared distances from fractional coordinate si (in cell c of nc) to the cells below
    and above along an axis of the given length, each shrunk by 1e-9 of the length (a lower
    bound despite round-off in the cell assignment)."""
    lo = (si - c / nc) * length - 1e-9 * length
    hi = ((c + 1) / nc - si) * length - 1e-9 * length
    return (lo * lo if lo > 0.0 else 0.0), (hi * hi if hi > 0.0 else 0.0)


@njit(cache=True, inline="always")
def _cell_pairs(x, rad, order, q0, e1, i, xi0, xi1, xi2, ri, skin, dxc, dxt, dyc, dzc, mx, my,
                mz, pi, pj, m, count, lo_cap, hi_cap):
    """The candidates ``order[q0:e1]`` of bubble i in one cell whose image is (mx, my, mz)
    (its offsets dxc + dxt, dyc, dzc), written from ``count`` as in :func:`_scan_bubble`;
    returns the new count. Branch-free compaction: every candidate is written at the next
    free place, which only advances when it is a pair (measured faster than a branch on the
    distance, which the CPU cannot predict). Where the region has room for all the cell's
    candidates the loop runs without the capacity test; unsigned indices (no wraparound
    tests)."""
    dim = x.shape[1]
    if lo_cap + count + (e1 - q0) <= hi_cap:
        w = np.uint64(lo_cap + count)
        for q in range(np.uint64(q0), np.uint64(e1)):
            j = np.uint64(order[q])
            dx = x[j, 0] - xi0 + dxc + dxt
            dy = x[j, 1] - xi1 + dyc
            d2 = dx * dx + dy * dy
            if dim == 3:
                dz = x[j, 2] - xi2 + dzc
                d2 += dz * dz
            cut = ri + rad[j] + skin
            pi[w] = i
            pj[w] = j
            m[w, 0] = mx
            m[w, 1] = my
            if dim == 3:
                m[w, 2] = mz
            w += np.uint64(1) if d2 < cut * cut else np.uint64(0)
        return np.int64(w) - lo_cap
    for q in range(np.uint64(q0), np.uint64(e1)):
        j = np.uint64(order[q])
        dx = x[j, 0] - xi0 + dxc + dxt
        dy = x[j, 1] - xi1 + dyc
        d2 = dx * dx + dy * dy
        if dim == 3:
            dz = x[j, 2] - xi2 + dzc
            d2 += dz * dz
        cut = ri + rad[j] + skin
        w = lo_cap + count
        if w < hi_cap:
            pi[w] = i
            pj[w] = j
            m[w, 0] = mx
            m[w, 1] = my
            if dim == 3:
                m[w, 2] = mz
        count += 1 if d2 < cut * cut else 0
    return count


@njit(cache=True)
def _scan_bubble(i, x, s, rad, box, tilt, ncell, skin, crmax, cell_of, start, order, pi, pj, m,
                 count, lo_cap, hi_cap):
    """Append the pairs (i, j > i) of bubble i to pi, pj, m from position ``count`` (kept
    within [lo_cap, hi_cap): beyond, the count still grows so the caller can retry); returns
    the new count. ``crmax[c]`` is the largest radius in cell c.

    Cells are visited in the order (z, y, x offsets, each -1, 0, 1) and the bubbles of a cell
    in index order. Along an axis of 3 or more cells the periodic image of a candidate is that
    of its cell (a wrap across the box edge), which is the minimum image ``-rint(s_j - s_i)``
    for every pair within the cutoff (the cells are at least a cutoff wide); along an axis
    scanned whole (fewer than 3 cells) it is ``-rint(s_j - s_i)``. In an orthogonal box a
    cell whose nearest point is ``R_i + skin`` plus the largest radius in that cell away or
    more is skipped (a bound: no listed pair is lost)."""
    dim = x.shape[1]
    ncx = ncell[0]
    ncy = ncell[1]
    ncz = ncell[2] if dim == 3 else 1
    c = cell_of[i]
    cx = c % ncx
    cy = (c // ncx) % ncy
    cz = c // (ncx * ncy)
    lx = box[0]
    ly = box[1]
    lz = box[2] if dim == 3 else 1.0
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2] if dim == 3 else 0.0
    ri = rad[i]
    wx = ncx >= 3
    wy = ncy >= 3
    wz = dim == 3 and ncz >= 3
    all_wrap = wx and wy and (wz or dim == 2)
    nox = 3 if wx else 1
    noy = 3 if wy else 1
    noz = 3 if wz else 1
    # squared gaps from x_i to the neighbour cells along each axis (orthogonal box): a cell
    # whose nearest point is beyond R_i + R_max + skin holds no pair of i (shrunk by a
    # relative 1e-9 of the box against round-off in the cell assignment)
    skip_far = tilt == 0.0
    gxl = gxh = gyl = gyh = gzl = gzh = 0.0
    if skip_far:
        if wx:
            gxl, gxh = _cell_gaps(s[i, 0], cx, ncx, lx)
        if wy:
            gyl, gyh = _cell_gaps(s[i, 1], cy, ncy, ly)
        if wz:
            gzl, gzh = _cell_gaps(s[i, 2], cz, ncz, lz)
    for iz in range(noz):
        gz = gzl if iz == 0 else (0.0 if iz == 1 else gzh)
        if not wz:
            gz = 0.0
        kzc = 0.0
        nz = cz
        if wz:
            nz = cz + iz - 1
            if nz < 0:
                nz += ncz
                kzc = -1.0
            elif nz >= ncz:
                nz -= ncz
                kzc = 1.0
        for iy in range(noy):
            gy = gyl if iy == 0 else (0.0 if iy == 1 else gyh)
            if not wy:
                gy = 0.0
            kyc = 0.0
            ny = cy
            if wy:
                ny = cy + iy - 1
                if ny < 0:
                    ny += ncy
                    kyc = -1.0
                elif ny >= ncy:
                    ny -= ncy
                    kyc = 1.0
            for ix in range(nox):
                gx = gxl if ix == 0 else (0.0 if ix == 1 else gxh)
                if not wx:
                    gx = 0.0
                kxc = 0.0
                nx = cx
                if wx:
                    nx = cx + ix - 1
                    if nx < 0:
                        nx += ncx
                        kxc = -1.0
                    elif nx >= ncx:
                        nx -= ncx
                        kxc = 1.0
                nc = nx + ncx * (ny + ncy * nz)
                if skip_far:
                    cc = ri + crmax[nc] + skin
                    if gz + gy + gx >= cc * cc:
                        continue  # the whole cell is beyond R_i + (its R_max) + skin
                q0 = _first_after(order, start[nc], start[nc + 1], i)
                if all_wrap:
                    # every axis has 3 or more cells: the images are the cell's; the same
                    # values as the general loop below, without its per-candidate selects
                    dxc = kxc * lx  # (added in the general loop's order: the same bits)
                    dxt = kyc * tilt * ly
                    dyc = kyc * ly
                    dzc = kzc * lz
                    count = _cell_pairs(x, rad, order, q0, start[nc + 1], i, xi0, xi1, xi2,
                                        ri, skin, dxc, dxt, dyc, dzc, np.int8(kxc),
                                        np.int8(kyc), np.int8(kzc), pi, pj, m, count, lo_cap,
                                        hi_cap)
                    continue
                for q in range(q0, start[nc + 1]):
                    j = order[q]
                    ky = kyc if wy else -np.rint(s[j, 1] - s[i, 1])
                    kx = kxc if wx else -np.rint(s[j, 0] - s[i, 0])
                    dx = x[j, 0] - xi0 + kx * lx + ky * tilt * ly
                    dy = x[j, 1] - xi1 + ky * ly
                    d2 = dx * dx + dy * dy
                    kz = 0.0
                    if dim == 3:
                        kz = kzc if wz else -np.rint(s[j, 2] - s[i, 2])
                        dz = x[j, 2] - xi2 + kz * lz
                        d2 += dz * dz
                    cut = ri + rad[j] + skin
                    # branch-free compaction: every candidate is written at the next free
                    # place, which only advances when it is a pair (measured faster than a
                    # branch on the distance, which the CPU cannot predict)
                    w = lo_cap + count
                    if w < hi_cap:
                        pi[w] = i
                        pj[w] = j
                        m[w, 0] = np.int8(kx)
                        m[w, 1] = np.int8(ky)
                        if dim == 3:
                            m[w, 2] = np.int8(kz)
                    count += 1 if d2 < cut * cut else 0
    return count


@njit(cache=True)
def _stencil_axis(c, nc, gl, gh, cmax2):
    """Along one axis of ``nc`` >= 3 cells, for a bubble in cell ``c`` with squared gaps
    ``gl``, ``gh`` to the cells below and above: the offsets to visit (``lo``..``hi`` of 0, 1,
    2 for -1, 0, +1: a side cell whose gap reaches ``cmax2`` is left out), the wrapped index
    of the cells below and above, and their periodic images (-1, 0 or 1)."""
    lo = 0 if gl < cmax2 else 1
    hi = 2 if gh < cmax2 else 1
    below = c - 1
    kb = 0.0
    if below < 0:
        below += nc
        kb = -1.0
    above = c + 1
    ka = 0.0
    if above >= nc:
        above -= nc
        ka = 1.0
    return lo, hi, below, above, kb, ka


@njit(cache=True)
def _scan_bubble_wrapped(i, x, s, rad, box, ncell, skin, rmax, crmax, cell_of, start,
                         order, pi, pj, m, count, lo_cap, hi_cap):
    """:func:`_scan_bubble` for an orthogonal box (tilt 0) with 3 or more cells along every
    axis, the common case: the same pairs in the same order, written the same way (the
    result is compared byte for byte in tests/engine/test_neighbors_scan.py), 1.3-1.4x
    faster in 3D and 1.25x in 2D at N = 10^4 (docs/benchmarks.md, "The pair-list scan").

    What differs is only how the loops run: the side cells beyond R_i + R_max + skin are
    left out of each axis's range, and a plane or row of cells is skipped as a whole, before
    its cells are read; a cell whose bubbles all precede i is skipped without the binary
    search. The candidate loop of a cell is :func:`_cell_pairs`, shared with the general
    loop's cells of a wrapped grid (inlined: as a call it cost 10-16% of the scan). The
    lines that read bubble i are the general loop's, written out: as a shared inlined helper
    they measured 1.05x the scan's time in 2D. A cell is left out when its nearest point is
    beyond R_i + skin + the largest radius in that cell (``crmax``; the axes and rows by the
    largest of all, ``rmax``): no bubble of it can be within R_i + R_j + skin."""
    dim = x.shape[1]
    ncx = ncell[0]
    ncy = ncell[1]
    ncz = ncell[2] if dim == 3 else 1
    c = cell_of[i]
    cx = c % ncx
    cy = (c // ncx) % ncy
    cz = c // (ncx * ncy)
    lx = box[0]
    ly = box[1]
    lz = box[2] if dim == 3 else 1.0
    xi0 = x[i, 0]
    xi1 = x[i, 1]
    xi2 = x[i, 2] if dim == 3 else 0.0
    ri = rad[i]
    cmax = ri + rmax + skin
    cmax2 = cmax * cmax
    gxl, gxh = _cell_gaps(s[i, 0], cx, ncx, lx)
    gyl, gyh = _cell_gaps(s[i, 1], cy, ncy, ly)
    xlo, xhi, xb, xa, kxb, kxa = _stencil_axis(cx, ncx, gxl, gxh, cmax2)
    ylo, yhi, yb, ya, kyb, kya = _stencil_axis(cy, ncy, gyl, gyh, cmax2)
    if dim == 3:
        gzl, gzh = _cell_gaps(s[i, 2], cz, ncz, lz)
        zlo, zhi, zb, za, kzb, kza = _stencil_axis(cz, ncz, gzl, gzh, cmax2)
    else:
        gzl = gzh = 0.0
        zlo, zhi, zb, za, kzb, kza = 1, 1, 0, 0, 0.0, 0.0
    for iz in range(zlo, zhi + 1):
        if iz == 0:
            gz, nz, kzc = gzl, zb, kzb
        elif iz == 1:
            gz, nz, kzc = 0.0, cz, 0.0
        else:
            gz, nz, kzc = gzh, za, kza
        dzc = kzc * lz
        mz = np.int8(kzc)
        for iy in range(ylo, yhi + 1):
            if iy == 0:
                gy, ny, kyc = gyl, yb, kyb
            elif iy == 1:
                gy, ny, kyc = 0.0, cy, 0.0
            else:
                gy, ny, kyc = gyh, ya, kya
            gzy = gz + gy
            if gzy >= cmax2:
                continue  # the whole row of cells is beyond R_i + R_max + skin
            row = ncx * (ny + ncy * nz)
            dyc = kyc * ly
            my = np.int8(kyc)
            for ix in range(xlo, xhi + 1):
                if ix == 0:
                    gx, nx, kxc = gxl, xb, kxb
                elif ix == 1:
                    gx, nx, kxc = 0.0, cx, 0.0
                else:
                    gx, nx, kxc = gxh, xa, kxa
                nc = row + nx
                cc = ri + crmax[nc] + skin
                if gzy + gx >= cc * cc:
                    continue  # the cell is beyond R_i + (its largest radius) + skin
                e1 = start[nc + 1]
                q0 = start[nc]
                if q0 < e1 and order[q0] <= i:
                    if order[e1 - 1] <= i:
                        continue  # every bubble of the cell precedes i
                    q0 = _first_after(order, q0, e1, i)
                count = _cell_pairs(x, rad, order, q0, e1, i, xi0, xi1, xi2, ri, skin,
                                    kxc * lx, 0.0, dyc, dzc, np.int8(kxc), my, mz, pi, pj, m,
                                    count, lo_cap, hi_cap)
    return count


@njit(cache=True)
def _cell_rmax(rad, cell_of, ncells):
    """(the largest radius, the largest radius in each of the ``ncells`` cells; 0 in an
    empty one), for the scans' test of a cell's reach."""
    crmax = np.zeros(ncells)
    rmax = 0.0
    for i in range(rad.shape[0]):
        r = rad[i]
        c = cell_of[i]
        if r > crmax[c]:
            crmax[c] = r
        if r > rmax:
            rmax = r
    return rmax, crmax


@njit(cache=True)
def _wrapped_grid(x, tilt, ncell):
    """Does :func:`_scan_bubble_wrapped` apply (tilt 0 and 3 or more cells on every axis)?"""
    dim = x.shape[1]
    ok = tilt == 0.0 and ncell[0] >= 3 and ncell[1] >= 3
    if dim == 3:
        ok = ok and ncell[2] >= 3
    return ok


@njit(cache=True)
def _scan_into(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, pi, pj, m):
    """Scan neighbouring cells into the buffers pi, pj, m (image vectors); returns the pair
    count, which exceeds the buffers' length when they were too short (then the caller
    retries with longer ones)."""
    n = x.shape[0]
    cap = pi.shape[0]
    rmax, crmax = _cell_rmax(rad, cell_of, start.shape[0] - 1)
    count = np.int64(0)  # not a literal: one compiled scan for every caller
    if _wrapped_grid(x, tilt, ncell):
        for i in range(n):
            count = _scan_bubble_wrapped(i, x, s, rad, box, ncell, skin, rmax, crmax, cell_of,
                                         start, order, pi, pj, m, count, np.int64(0), cap)
    else:
        for i in range(n):
            count = _scan_bubble(i, x, s, rad, box, tilt, ncell, skin, crmax, cell_of, start,
                                 order, pi, pj, m, count, np.int64(0), cap)
    return count


def _pair_buffers(size: int, dim: int):
    """(pi, pj, m) of ``size`` pairs, allocated by numpy: an array of 4 MiB or more then gets
    transparent huge pages where the system offers them on request (numpy asks), while
    numba's own allocation touches 4 KiB pages one fault at a time (24 MB filled in a
    compiled loop: 19.5 ms allocated there, 4.5 ms allocated by numpy, on a 2-core virtual
    machine; docs/benchmarks.md)."""
    return (np.empty(size, np.int32), np.empty(size, np.int32),
            np.empty((size, dim), np.int8))  # each image component is -1, 0 or 1 here


def _pairs_from_cells(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, cap):
    """Scan neighbouring cells; return (count, pi, pj, m) with m the image vectors.

    If more than ``cap`` pairs are found, count is returned > cap and the caller retries.
    """
    pi, pj, m = _pair_buffers(cap, x.shape[1])
    count = _scan_into(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, pi, pj, m)
    return count, pi, pj, m


BUILD_CHUNK = 4096  # bubbles per chunk of the threaded pair-list build


@njit(parallel=True, cache=True)
def _scan_chunks_par(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, bpi, bpj, bm,
                     per, counts):
    """The bubbles in chunks of BUILD_CHUNK on threads, chunk c's pairs written from
    ``c * per`` in bpi, bpj, bm and counted in ``counts[c]`` (beyond ``per``: overflowed)."""
    n = x.shape[0]
    nch = counts.shape[0]
    rmax, crmax = _cell_rmax(rad, cell_of, start.shape[0] - 1)
    wrapped = _wrapped_grid(x, tilt, ncell)
    for c in prange(nch):
        cnt = np.int64(0)
        lo = c * per
        if wrapped:
            for i in range(c * BUILD_CHUNK, min(n, (c + 1) * BUILD_CHUNK)):
                cnt = _scan_bubble_wrapped(i, x, s, rad, box, ncell, skin, rmax, crmax,
                                           cell_of, start, order, bpi, bpj, bm, cnt, lo,
                                           lo + per)
        else:
            for i in range(c * BUILD_CHUNK, min(n, (c + 1) * BUILD_CHUNK)):
                cnt = _scan_bubble(i, x, s, rad, box, tilt, ncell, skin, crmax, cell_of,
                                   start, order, bpi, bpj, bm, cnt, lo, lo + per)
        counts[c] = cnt


@njit(parallel=True, cache=True)
def _join_chunks_par(bpi, bpj, bm, counts, per, pi, pj, m):
    """The chunks' pairs joined in chunk order into pi, pj, m (the serial order)."""
    nch = counts.shape[0]
    dim = bm.shape[1]
    offs = np.zeros(nch + 1, np.int64)
    for c in range(nch):
        offs[c + 1] = offs[c] + counts[c]
    mf = m.reshape(-1)
    bmf = bm.reshape(-1)
    for c in prange(nch):
        lo = c * per
        o = offs[c]
        k = counts[c]
        pi[o:o + k] = bpi[lo:lo + k]
        pj[o:o + k] = bpj[lo:lo + k]
        mf[o * dim:(o + k) * dim] = bmf[lo * dim:(lo + k) * dim]


def _pairs_from_cells_par(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, cap):
    """:func:`_pairs_from_cells` on threads: the bubbles in chunks of BUILD_CHUNK, each chunk's
    pairs in its own region of the output, then joined in chunk order (the serial order).
    Each chunk's region holds ``cap`` pairs in proportion to its bubbles. Returns (count, pi,
    pj, m, need): ``need`` > 0 (the capacity to retry with) when a chunk's region
    overflowed."""
    n, dim = x.shape
    nch = (n + BUILD_CHUNK - 1) // BUILD_CHUNK
    full = min(BUILD_CHUNK, n)  # bubbles of a full chunk
    per = max(1, (cap * full + n - 1) // max(n, 1))  # each chunk's region: cap in proportion
    bpi, bpj, bm = _pair_buffers(per * nch, dim)
    counts = np.zeros(nch, np.int64)
    _scan_chunks_par(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, bpi, bpj, bm,
                     per, counts)
    worst = int(counts.max()) if nch else 0
    total = int(counts.sum())
    if worst > per:
        return total, bpi[:0], bpj[:0], bm[:0], (worst * n + full - 1) // full
    pi, pj, m = _pair_buffers(total, dim)
    _join_chunks_par(bpi, bpj, bm, counts, per, pi, pj, m)
    return total, pi, pj, m, 0


@njit(cache=True, inline="always")
def _bubble_shift(x, x_ref, rad, rad_ref, i, dim):
    """|x_i - x_ref_i| + max(R_i - R_ref_i, 0): bubble i's shift since the build."""
    d2 = 0.0
    for k in range(dim):
        dk = x[i, k] - x_ref[i, k]
        d2 += dk * dk
    g = rad[i] - rad_ref[i]
    return math.sqrt(d2) + (g if g > 0.0 else 0.0)


SHIFT_STRIP = 512  # bubbles per strip of the shift loops (their buffer stays in the L1 cache)


@njit(cache=True)
def _shift_strip(x, x_ref, rad, rad_ref, u, lo, hi):
    """u[i - lo] = :func:`_bubble_shift` of bubbles [lo, hi), the same values: the
    components written out, so that the loop vectorises (LLVM does not vectorise the loop
    over ``dim`` inside, nor a loop that keeps a floating-point maximum). The sum of squares
    leaves out the 0.0 it starts from there: a square is never -0.0, so 0.0 + a square is
    that square, bit for bit."""
    dim = x.shape[1]
    lo = np.uint64(lo)
    if dim == 2:
        for i in range(lo, np.uint64(hi)):  # unsigned: no wraparound
            d0 = x[i, 0] - x_ref[i, 0]
            d1 = x[i, 1] - x_ref[i, 1]
            g = rad[i] - rad_ref[i]
            u[i - lo] = math.sqrt(d0 * d0 + d1 * d1) + (g if g > 0.0 else 0.0)
    else:
        for i in range(lo, np.uint64(hi)):
            d0 = x[i, 0] - x_ref[i, 0]
            d1 = x[i, 1] - x_ref[i, 1]
            d2 = x[i, 2] - x_ref[i, 2]
            g = rad[i] - rad_ref[i]
            u[i - lo] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + (g if g > 0.0 else 0.0)


_INF_BITS = np.int64(0x7FF0000000000000)  # the bits of +inf as an int64


@njit(cache=True)
def _strip_max(u, count, best):
    """The largest of ``best`` (0 or more) and u[:count], where every u is +0.0 or more, or
    NaN, which never wins (as ``>`` in the loops before the strips). Taken on the bits: for
    values from +0.0 to +inf the int64 of the bits orders as the values, a NaN's bits are
    beyond +inf's and are counted as 0, so the loop is an integer maximum, which
    vectorises. ``u`` is a scratch buffer: its first entry is overwritten (the maximum's bits
    are read back as a float through it, without allocating on the hot path)."""
    ub = u.view(np.int64)
    m = np.int64(0)
    for t in range(np.uint64(0), np.uint64(count)):
        k = ub[t]
        m = max(m, k if k <= _INF_BITS else np.int64(0))
    ub[0] = m
    v = u[0]
    return v if v > best else best


@njit(cache=True)
def _max_shift_range(x, x_ref, rad, rad_ref, lo, hi):
    """The largest :func:`_bubble_shift` of bubbles [lo, hi) (0 at least; 2D or 3D): in
    strips of :data:`SHIFT_STRIP`, the shifts of a strip by a loop that vectorises
    (:func:`_shift_strip`), then their maximum (measured 1.5-1.7x faster than one loop doing
    both, 2D and 3D, N = 10^4 and 10^5; the same value)."""
    u = np.empty(SHIFT_STRIP)
    best = 0.0
    for a in range(np.uint64(lo), np.uint64(hi), np.uint64(SHIFT_STRIP)):
        b = min(np.uint64(hi), a + np.uint64(SHIFT_STRIP))
        _shift_strip(x, x_ref, rad, rad_ref, u, a, b)
        best = _strip_max(u, b - a, best)
    return best


@njit(cache=True)
def _max_shift(x, x_ref, rad, rad_ref):
    return _max_shift_range(x, x_ref, rad, rad_ref, np.int64(0), x.shape[0])


@njit(parallel=True, cache=True)
def _max_shift_par(x, x_ref, rad, rad_ref):
    n = x.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    part = np.zeros(nb)
    for b in prange(nb):
        part[b] = _max_shift_range(x, x_ref, rad, rad_ref, b * BUBBLE_BLOCK,
                                   min(n, (b + 1) * BUBBLE_BLOCK))
    best = 0.0
    for b in range(nb):
        if part[b] > best:
            best = part[b]
    return best


def max_shift(x, x_ref, rad, rad_ref):
    """max_i ( |x_i - x_ref_i| + max(R_i - R_ref_i, 0) ): displacement from the (affinely
    mapped) build position plus radius growth (a maximum: the same on any thread count)."""
    if threaded(x.shape[0], MIN_BUBBLES):
        return _max_shift_par(x, x_ref, rad, rad_ref)
    return _max_shift(x, x_ref, rad, rad_ref)


@njit(cache=True)
def _window(c, nc):
    """(first, count) of the cells within 2 of cell c along a periodic axis of nc cells
    (the whole axis, each cell once, when it has 5 or fewer)."""
    if nc <= 5:
        return 0, nc
    return c - 2, 5


@njit(cache=True, inline="always")
def _shift_pass(x, x_ref, rad, rad_ref, cell_of, budget, t1, t2, hot, hv, lo, hi):
    """Bubbles [lo, hi) of the local test's pass: each cell's two largest shifts into t1,
    t2 and the bubbles of half ``budget`` or more into hot, hv (their capacity); returns how
    many, or -1 for a shift that is not below ``budget`` (NaN too) or more than the
    capacity."""
    dim = x.shape[1]
    cap = hot.shape[0]
    half = 0.5 * budget
    nh = 0
    for i in range(np.uint64(lo), np.uint64(hi)):
        v = _bubble_shift(x, x_ref, rad, rad_ref, i, dim)
        if not v < budget:  # (NaN too)
            return -1
        c = cell_of[i]
        # the cell's two largest, without a branch (1.9x faster than with one, 3D and 2D
        # at N = 10^6)
        a1 = t1[c]
        t2[c] = max(t2[c], min(a1, v))
        t1[c] = max(a1, v)
        if v >= half:
            if nh == cap:
                return -1
            hot[nh] = i
            hv[nh] = v
            nh += 1
    return nh


@njit(cache=True)
def _local_shift_ok(x, x_ref, rad, rad_ref, cell_of, ncell, budget):
    """Is ``m_i + m_j < budget`` for every two bubbles whose build positions lie in cells
    within 2 of each other along every axis (``m`` as in :func:`max_shift`; ``cell_of`` a
    grid of cells at least ``2 R_max + skin`` wide over the build positions), and every
    ``m_i < budget``? Then no pair can have come into contact unseen
    (:meth:`PairList.is_valid`). False for a shift that is not finite.

    One pass over the bubbles keeps the two largest shifts of every cell and lists the
    bubbles with ``m_i >= budget / 2`` (the larger of any two that reach the budget is one);
    each of those is then checked against the largest other shift of the cells around it.
    More of them than ``n / 32`` (at least 64) gives False: the list is near its end."""
    n = x.shape[0]
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    t1 = np.zeros(nx * ny * nz)
    t2 = np.zeros(nx * ny * nz)
    cap = max(64, n // 32)
    hot = np.empty(cap, np.int64)
    hv = np.empty(cap)
    nh = _shift_pass(x, x_ref, rad, rad_ref, cell_of, budget, t1, t2, hot, hv, np.int64(0), n)
    if nh < 0:
        return False
    for h in range(nh):
        if not _hot_ok(hv[h], cell_of[hot[h]], t1, t2, nx, ny, nz, budget):
            return False
    return True


@njit(cache=True, inline="always")
def _hot_ok(v, c, t1, t2, nx, ny, nz, budget):
    """Does a bubble of shift ``v`` in cell ``c`` have, in every cell within 2 of its own,
    no other shift that reaches ``budget`` with it (``t1, t2`` the cells' two largest)?"""
    cx = c % nx
    cy = (c // nx) % ny
    cz = c // (nx * ny)
    z0, kz = _window(cz, nz)
    y0, ky = _window(cy, ny)
    x0, kx = _window(cx, nx)
    for az in range(kz):
        bz = (z0 + az) % nz
        for ay in range(ky):
            by = (y0 + ay) % ny
            for ax in range(kx):
                b = (x0 + ax) % nx + nx * (by + ny * bz)
                # the largest shift of cell b other than this bubble's own
                other = t2[b] if b == c and t1[b] == v else t1[b]
                if not v + other < budget:
                    return False
    return True


@njit(parallel=True, cache=True)
def _local_shift_ok_par(x, x_ref, rad, rad_ref, cell_of, ncell, budget, parts):
    """:func:`_local_shift_ok` on threads, the same answer: the bubbles in ``parts``
    contiguous ranges, each keeping the two largest shifts of every cell and its hot bubbles
    in arrays of its own; the cells' two largest then merged (maxima: the same values for
    any partition), and the hot bubbles checked against them. Holds ``2 parts`` floats a
    cell while it runs."""
    n = x.shape[0]
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    ncl = nx * ny * nz
    cap = max(64, n // 32)
    tt = np.zeros((parts, 2, ncl))
    hot = np.empty((parts, cap), np.int64)
    hv = np.empty((parts, cap))
    nh = np.zeros(parts, np.int64)
    for p in prange(parts):
        nh[p] = _shift_pass(x, x_ref, rad, rad_ref, cell_of, budget, tt[p, 0], tt[p, 1],
                            hot[p], hv[p], p * n // parts, (p + 1) * n // parts)
    if nh.min() < 0 or nh.sum() > cap:
        return False
    # the two largest of each cell over the parts (the top two of the union of the parts'
    # top twos), into part 0's arrays
    for c in prange(ncl):
        m1 = 0.0
        m2 = 0.0
        for p in range(parts):
            for k in range(2):
                v = tt[p, k, c]
                m2 = max(m2, min(m1, v))
                m1 = max(m1, v)
        tt[0, 0, c] = m1
        tt[0, 1, c] = m2
    t1 = tt[0, 0]
    t2 = tt[0, 1]
    ok = np.ones(parts, np.bool_)
    for p in prange(parts):
        for h in range(nh[p]):
            if not _hot_ok(hv[p, h], cell_of[hot[p, h]], t1, t2, nx, ny, nz, budget):
                ok[p] = False
                break
    return ok.all()


@njit(cache=True)
def _incidence(n, pi, pj, inc):
    """CSR of the pairs of each bubble in pair-list order: (start [n + 1], entries inc [2p],
    filled here) with entry ``2q`` (the bubble is pair q's i) or ``2q + 1`` (its j)."""
    p = pi.shape[0]
    start = np.zeros(n + 1, np.int64)
    for q in range(p):
        start[pi[q] + 1] += 1
        start[pj[q] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    for q in range(p):
        a = pi[q]
        inc[fill[a]] = 2 * q
        fill[a] += 1
        b = pj[q]
        inc[fill[b]] = 2 * q + 1
        fill[b] += 1
    return start, inc


@njit(parallel=True, cache=True)
def _owner_partition(n, pi, pj, nblk, block):
    """The owner blocks of :meth:`PairList.owners` (see there). Returns (ok, bb, qq, sb,
    rstart, recv, estart, xin); ok is False when the list is not sorted by i with i < j, or
    a bubble's pairs reach across a whole sum block (then the serial kernels serve). One
    threaded pass over the pairs finds the cross pairs; the rest works on them only."""
    p = pi.shape[0]
    nsum = max(1, -(-p // block))  # sum blocks
    nblk = max(1, min(nblk, nsum))
    bb = np.zeros(nblk + 1, np.int64)
    qq = np.zeros(nblk + 1, np.int64)
    sb = np.zeros(nblk + 1, np.int64)
    bb[nblk] = n
    qq[nblk] = p
    sb[nblk] = nsum
    bad = (False, bb, qq, sb, sb, sb, sb, pi[:0].copy())
    for c in range(1, nblk):
        sb[c] = (c * nsum) // nblk  # this owner's first sum block
        b0 = sb[c] * block
        qa = b0
        while qa > 0 and pi[qa - 1] == pi[b0] and b0 - qa < block:
            qa -= 1
        if b0 - qa >= block:
            return bad
        bb[c] = pi[b0]
        qq[c] = qa
        if bb[c] <= bb[c - 1]:
            return bad
    # each owner's cross pairs (its j held by a later owner) in its own region of xbuf
    xbuf = np.empty(p, pi.dtype)
    cnt = np.zeros(nblk, np.int64)
    okb = np.ones(nblk, np.bool_)
    for o in prange(nblk):
        hi = bb[o + 1]
        k = qq[o]
        good = True
        for q in range(qq[o], qq[o + 1]):
            i = pi[q]
            j = pj[q]
            if i >= j or i < bb[o] or (q > 0 and i < pi[q - 1]):
                good = False
            if j >= hi:
                xbuf[k] = q
                k += 1
        cnt[o] = k - qq[o]
        okb[o] = good
    for o in range(nblk):
        if not okb[o]:
            return bad
    # each bubble's cross pairs as j, in pair order
    xstart = np.zeros(n + 1, np.int64)
    nc = 0
    for o in range(nblk):
        nc += cnt[o]
        for k in range(qq[o], qq[o] + cnt[o]):
            xstart[pj[xbuf[k]] + 1] += 1
    for i in range(n):
        xstart[i + 1] += xstart[i]
    xin = np.empty(nc, pi.dtype)
    fill = xstart[:-1].copy()
    for o in range(nblk):
        for k in range(qq[o], qq[o] + cnt[o]):
            q = xbuf[k]
            j = pj[q]
            xin[fill[j]] = q
            fill[j] += 1
    # the bubbles that receive cross pairs (receivers), by owner, and where their entries
    # start: an owner visits its receivers only, not all its bubbles
    nr = 0
    for i in range(n):
        if xstart[i + 1] > xstart[i]:
            nr += 1
    recv = np.empty(nr, np.int64)
    estart = np.empty(nr + 1, np.int64)
    rstart = np.zeros(nblk + 1, np.int64)
    w = 0
    o = 0
    for i in range(n):
        while i >= bb[o + 1]:
            o += 1
            rstart[o] = w
        if xstart[i + 1] > xstart[i]:
            recv[w] = i
            estart[w] = xstart[i]
            w += 1
    while o < nblk:
        o += 1
        rstart[o] = w
    estart[nr] = nc
    return True, bb, qq, sb, rstart, recv, estart, xin


@njit(cache=True)
def _image_counts(x, xw, box, tilt, k):
    """k [n, dim] = rint(H^-1 (x - xw)), the box vectors that wrapping moved each bubble by
    (H = :func:`box_matrix`, upper triangular: solved from the last axis up; x - xw is an
    integer combination of its columns up to round-off, so the integers are exact). Returns
    whether any is non-zero. (``np.linalg.solve`` with N right-hand sides took 85 ms of a
    3D build at N = 10^6.)"""
    return _image_counts_range(x, xw, box, tilt, k, np.int64(0), x.shape[0])


@njit(cache=True)
def _frac_range(xw, box, tilt, s, lo, hi):
    """Fractional coordinates ``s`` of the wrapped positions ``xw``, bubbles [lo, hi): the
    array form's operations (``s_y = y / L_y``, ``s_x = (x - tilt y) / L_x``, ``s_z = z /
    L_z``, clipped to [0, 1)) one bubble at a time, so the same bits."""
    dim = xw.shape[1]
    top = np.nextafter(1.0, 0.0)
    for i in range(np.uint64(lo), np.uint64(hi)):
        for a in range(dim):
            if a == 0:
                v = (xw[i, 0] - tilt * xw[i, 1]) / box[0]
            else:
                v = xw[i, a] / box[a]
            s[i, a] = 0.0 if v < 0.0 else (top if v > top else v)


@njit(cache=True)
def _finite_range(x, rad, lo, hi):
    """Are the positions and radii of bubbles [lo, hi) finite, and the radii not negative?"""
    dim = x.shape[1]
    ok = True
    for i in range(np.uint64(lo), np.uint64(hi)):
        for a in range(dim):
            ok &= math.isfinite(x[i, a])
        ok &= math.isfinite(rad[i]) and not rad[i] < 0.0
    return ok


@njit(parallel=True, cache=True)
def _wrap_frac_par(x, rad, box, tilt, xw, s):
    """:func:`foamlab.engine.geometry.wrap_positions` into ``xw`` and :func:`_frac_range`
    into ``s`` on threads, in blocks of BUBBLE_BLOCK bubbles (disjoint writes: the same
    bits on any thread count); returns whether every position and radius is finite and no
    radius negative (:func:`check_finite_state`'s test of them; the values written are
    then to be dropped)."""
    n = x.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    ok = np.zeros(nb, np.bool_)
    for b in prange(nb):
        lo = b * BUBBLE_BLOCK
        hi = min(n, lo + BUBBLE_BLOCK)
        ok[b] = _finite_range(x, rad, lo, hi)
        _wrap_range(x, box, tilt, xw, lo, hi)
        _frac_range(xw, box, tilt, s, lo, hi)
    return ok.all()


@njit(cache=True)
def _image_counts_range(x, xw, box, tilt, k, lo, hi):
    """:func:`_image_counts` for bubbles [lo, hi)."""
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    moved = False
    for i in range(np.uint64(lo), np.uint64(hi)):
        if dim == 3:
            kz = np.rint((x[i, 2] - xw[i, 2]) / box[2])
            k[i, 2] = np.int64(kz)
            moved |= kz != 0.0
        ky = np.rint((x[i, 1] - xw[i, 1]) / ly)
        kx = np.rint((x[i, 0] - xw[i, 0] - ky * tilt * ly) / lx)
        k[i, 1] = np.int64(ky)
        k[i, 0] = np.int64(kx)
        moved |= ky != 0.0 or kx != 0.0
    return moved


@njit(parallel=True, cache=True)
def _image_counts_par(x, xw, box, tilt, k):
    """:func:`_image_counts` on threads (blocks of BUBBLE_BLOCK bubbles)."""
    n = x.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    part = np.zeros(nb, np.bool_)
    for b in prange(nb):
        part[b] = _image_counts_range(x, xw, box, tilt, k, b * BUBBLE_BLOCK,
                                      min(n, (b + 1) * BUBBLE_BLOCK))
    return part.any()


@njit(cache=True)
def _shift_images_range(m, k, pi, pj, lo, hi):
    """:func:`_shift_images` for pairs [lo, hi)."""
    dim = m.shape[1]
    for q in range(np.uint64(lo), np.uint64(hi)):
        i = pi[q]
        j = pj[q]
        for a in range(dim):
            v = np.int64(m[q, a]) + k[i, a] - k[j, a]
            if v > 127 or v < -127:
                return False
            m[q, a] = np.int8(v)
    return True


@njit(parallel=True, cache=True)
def _shift_images_par(m, k, pi, pj):
    """:func:`_shift_images` on threads (blocks of PAIR_BLOCK pairs, each pair its own)."""
    p = pi.shape[0]
    nb = (p + PAIR_BLOCK - 1) // PAIR_BLOCK
    part = np.zeros(nb, np.bool_)
    for b in prange(nb):
        part[b] = _shift_images_range(m, k, pi, pj, b * PAIR_BLOCK,
                                      min(p, (b + 1) * PAIR_BLOCK))
    return part.all()


@njit(cache=True)
def _shift_images(m, k, pi, pj):
    """m[q] += k[pi[q]] - k[pj[q]] in place (int8 image vectors, int64 shifts); False (m then
    partly shifted) when a component leaves [-127, 127]."""
    return _shift_images_range(m, k, pi, pj, np.int64(0), pi.shape[0])


def check_finite_state(x: np.ndarray, rad: np.ndarray, box: np.ndarray, tilt: float) -> None:
    """Raise :class:`~foamlab.engine.errors.NonFiniteState` unless positions, radii, box and
    tilt are finite and the box sides and radii positive: the cell list indexes by them."""
    if not (np.isfinite(x).all() and np.isfinite(rad).all() and math.isfinite(tilt)
            and np.isfinite(box).all() and (box > 0).all() and not (rad < 0).any()):
        what = ("positions" if not np.isfinite(x).all() else
                "radii" if not np.isfinite(rad).all() or (rad < 0).any() else "box")
        raise NonFiniteState(
            f"the state became non-finite ({what}): the integration step is far too large "
            "for this foam (beyond the stability limit); use a smaller integrator.dt, or pc2")


@njit(cache=True, inline="always")
def _offset_key(cc, nc3, a, b, n):
    """The scan's visiting rank of pair (a, b) within row a: the neighbour cell's offset
    (z, y, x, each -1, 0, 1 as 0, 1, 2; an axis of fewer than 3 cells is one), then b."""
    k = 0
    for ax in range(3):
        off = 0
        if nc3[ax] >= 3:
            t = cc[b, ax] - cc[a, ax]
            if t < 0:
                t += nc3[ax]
            off = 1 if t == 0 else (2 if t == 1 else 0)
        k = 3 * k + off
    return k * n + b


@njit(cache=True, inline="always")
def _cell_coords_range(cell_of, ncell, cc, lo, hi):
    """The cell coordinates (z, y, x) of bubbles [lo, hi) into cc."""
    ncx = ncell[0]
    ncy = ncell[1]
    for b in range(lo, hi):
        c = cell_of[b]
        cc[b, 2] = c % ncx
        cc[b, 1] = (c // ncx) % ncy
        cc[b, 0] = c // (ncx * ncy)


@njit(cache=True, inline="always")
def _renumbered_pair(pi, pj, inv, q):
    """Pair q renumbered: (lower, higher new index, the sign of its image)."""
    a = inv[pi[q]]
    b = inv[pj[q]]
    if a > b:
        return b, a, np.int8(-1)
    return a, b, np.int8(1)


@njit(cache=True)
def _sort_rows(npj, nm, cc, nc3, rstart, r0, r1, key, n):
    """Sort rows [r0, r1) (row r: entries ``rstart[r]`` to ``rstart[r + 1]``) of (npj, nm)
    by :func:`_offset_key`, by insertion (a few pairs a row; the keys are distinct)."""
    dim = nm.shape[1]
    for r in range(r0, r1):
        lo = rstart[r]
        hi = rstart[r + 1]
        for u in range(lo, hi):
            key[u - lo] = _offset_key(cc, nc3, r, npj[u], n)
        for u in range(lo + 1, hi):
            kk = key[u - lo]
            jj = npj[u]
            m0 = nm[u, 0]
            m1 = nm[u, 1]
            m2 = nm[u, 2] if dim == 3 else np.int8(0)
            v = u - 1
            while v >= lo and key[v - lo] > kk:
                key[v + 1 - lo] = key[v - lo]
                npj[v + 1] = npj[v]
                for d in range(dim):
                    nm[v + 1, d] = nm[v, d]
                v -= 1
            key[v + 1 - lo] = kk
            npj[v + 1] = jj
            nm[v + 1, 0] = m0
            nm[v + 1, 1] = m1
            if dim == 3:
                nm[v + 1, 2] = m2


@njit(cache=True)
def _reordered_pairs(pi, pj, m, inv, cell_of, ncell, npi, npj, nm, row):
    """The pair list (pi, pj, m) of a state whose bubbles were then renumbered (old bubble b
    is new ``inv[b]``, the new bubbles in cell order: ``cell_of`` their cells, ascending),
    written into (npi, npj, nm) in the order the scan gives for the renumbered state: each
    pair as (lower, higher) new index (the image negated where the two swap), the rows by i,
    and within a row the j by the scan's visiting order, the neighbour cell's offset (z, y,
    x, each -1, 0, 1; an axis of fewer than 3 cells is one) and then j
    (:func:`_offset_key`). The same pairs: the scan tests a pair's distance the same way
    from either end (a negated difference rounds to the negated value). ``row`` [n + 1,
    zeros] is work space; the rest (the cell coordinates, 12 bytes a bubble, and the keys of
    the longest row) is allocated here, so that the re-sort's peak memory stays near the two
    lists'."""
    p = pi.shape[0]
    dim = m.shape[1]
    n = inv.shape[0]
    nc3 = (ncell[2] if dim == 3 else 1, ncell[1], ncell[0])
    # the cell coordinates (z, y, x) of each new bubble (each below the cell count, at most
    # 4 n: int32 for any N below 5e8)
    cc = np.empty((n, 3), np.int32)
    _cell_coords_range(cell_of, ncell, cc, np.int64(0), n)
    for q in range(p):
        a, b, sign = _renumbered_pair(pi, pj, inv, q)
        row[a + 1] += 1
    longest = 0
    for r in range(n):
        longest = max(longest, row[r + 1])
        row[r + 1] += row[r]
    for q in range(p):
        a, b, sign = _renumbered_pair(pi, pj, inv, q)
        w = row[a]
        row[a] += 1
        npi[w] = a
        npj[w] = b
        for d in range(dim):
            nm[w, d] = sign * m[q, d]
    # row r now ends where row r + 1 began: shifted by one, the rows' starts again
    for r in range(n, 0, -1):
        row[r] = row[r - 1]
    row[0] = 0
    # each row in the scan's order of its j
    _sort_rows(npj, nm, cc, nc3, row, np.int64(0), n, np.empty(longest, np.int64), n)


@njit(parallel=True, cache=True)
def _reordered_pairs_par(pi, pj, m, inv, cell_of, ncell, npi, npj, nm, parts):
    """:func:`_reordered_pairs` on threads, the same list: the pairs in ``parts`` contiguous
    ranges, each counting its pairs a row (``parts`` int32 counts a bubble); a row's pairs
    then go where the serial scatter puts them (the ranges' counts before it, in range
    order), and the rows are sorted in ``parts`` ranges of bubbles."""
    p = pi.shape[0]
    dim = m.shape[1]
    n = inv.shape[0]
    nc3 = (ncell[2] if dim == 3 else 1, ncell[1], ncell[0])
    cc = np.empty((n, 3), np.int32)
    for k in prange(parts):
        _cell_coords_range(cell_of, ncell, cc, k * n // parts, (k + 1) * n // parts)
    cnt = np.zeros((parts, n), np.int32)
    for k in prange(parts):
        for q in range(k * p // parts, (k + 1) * p // parts):
            a, b, sign = _renumbered_pair(pi, pj, inv, q)
            cnt[k, a] += 1
    # the rows' starts (a running sum over the rows), then each range's place in each row
    rstart = np.empty(n + 1, np.int64)
    rstart[0] = 0
    longest = 0
    for r in range(n):
        c = 0
        for k in range(parts):
            c += cnt[k, r]
        longest = max(longest, c)
        rstart[r + 1] = rstart[r] + c
    for k in prange(parts):
        for r in range(k * n // parts, (k + 1) * n // parts):
            w = rstart[r]
            for h in range(parts):
                c = cnt[h, r]
                cnt[h, r] = w  # (now the next free place of range h in row r)
                w += c
    for k in prange(parts):
        for q in range(k * p // parts, (k + 1) * p // parts):
            a, b, sign = _renumbered_pair(pi, pj, inv, q)
            w = cnt[k, a]
            cnt[k, a] = w + 1
            npi[w] = a
            npj[w] = b
            for d in range(dim):
                nm[w, d] = sign * m[q, d]
    for k in prange(parts):
        _sort_rows(npj, nm, cc, nc3, rstart, k * n // parts, (k + 1) * n // parts,
                   np.empty(longest, np.int64), n)


SORT_MIN_N = 4096
SORT_EVERY = 10


def box_matrix(box: np.ndarray, tilt: float) -> np.ndarray:
    """H with the lattice vectors as columns: (Lx,0[,0]), (tilt*Ly, Ly[,0]), (0,0,Lz)."""
    h = np.diag(np.asarray(box, dtype=np.float64))
    h[0, 1] = tilt * box[1]
    return h


def perpendicular_widths(box: np.ndarray, tilt: float) -> np.ndarray:
    """Distances between opposite faces of the sheared cell, shape [dim]."""
    w = np.array(box, dtype=np.float64)
    w[0] = box[0] / math.sqrt(1.0 + tilt * tilt)
    return w


def cell_grid(box: np.ndarray, tilt: float, cutoff: float, n: int) -> np.ndarray:
    """Cells per axis (3 entries, 1 for z in 2D) of a grid over the (sheared) box whose
    perpendicular widths are all at least ``cutoff``: an axis with fewer than 3 is one cell,
    and the count is capped so that empty cells never dominate memory (at most 4n cells)."""
    widths = perpendicular_widths(box, tilt)
    # (capped at 2^40 per axis before the integer cast: no overflow for any geometry)
    ncell = np.clip(np.floor(widths / max(cutoff, 1e-300)), 1, 2.0**40).astype(np.int64)
    ncell[ncell < 3] = 1
    # also cap cell count so empty cells never dominate memory (>= 1 particle per cell)
    while math.prod(int(c) for c in ncell) > max(4 * n, 1):
        k = int(np.argmax(ncell))
        ncell[k] = max(ncell[k] // 2, 1)
        if ncell[k] < 3:
            ncell[k] = 1
    if box.shape[0] == 2:
        ncell = np.array([ncell[0], ncell[1], 1], np.int64)
    return ncell


class PairList:
    """Verlet list of candidate contacts; rebuilt by :meth:`ensure` when it may be stale.

    Attributes (valid after a build): ``pi, pj`` [p] int32, ``m`` [p, dim] int8 image vectors,
    ``n_builds`` number of builds so far.
    """

    def __init__(self, skin: float):
        if not skin > 0:
            raise ValueError("skin must be positive")
        self.skin = float(skin)
        self.n_builds = 0
        self.pi = np.empty(0, np.int32)
        self.pj = np.empty(0, np.int32)
        self.m = np.empty((0, 2), np.int8)
        self.cell_order = np.empty(0, np.int64)
        self._sort_cells = None  # (cells, grid) of a build that a re-sort follows
        self._cells = None  # (version, cells, grid) of the local validity test
        self._geom = None
        self._img = None  # (m, image pairs) of :attr:`images`, for this list's m
        self._inc = None  # (start, entries) of :meth:`incidence`, for this list
        self._own = None  # (key, partition) of :meth:`owners`, for this list
        # (partition, buffers) the threaded scatters keep with it (effects.elastic._owners)
        self._scatter = None
        self._scratch = None
        self.wrapped_any = False  # did the last build move a bubble to another image?
        self._cap = 0
        self._chunk_margin = 1.0  # threaded build: chunk region / its share of the capacity
        self._x_ref = None
        self._rad_ref = None
        # changes whenever the reference positions or radii do (a build, a removal, a load):
        # a shift computed against them earlier (:meth:`shift_reference`) is then stale
        self.version = 0
        self._box_ref = None
        self._tilt_ref = 0.0
        self._rmax_ref = 0.0

    @property
    def n_pairs(self) -> int:
        return int(self.pi.shape[0])

    def geometry(self, x, rad, box, tilt):
        """(r [p, dim], d [p], s [p]) of the listed pairs for this state, in reused buffers."""
        p, dim = self.n_pairs, x.shape[1]
        if self._geom is None or self._geom[1].shape[0] != p or self._geom[0].shape[1] != dim:
            self._geom = (np.empty((p, dim)), np.empty(p), np.empty(p))
        r, d, s = self._geom
        kern = _pair_geometry_par if threaded(p, MIN_PAIRS) else pair_geometry
        kern(x, rad, self.pi, self.pj, self.m, np.asarray(box, dtype=np.float64), float(tilt),
             r, d, s, self.images)
        return r, d, s

    @property
    def images(self) -> np.ndarray:
        """The listed pairs across the box's faces (nonzero image vector), sorted indices
        (uint64), found once per list (:func:`_image_pairs`)."""
        if self._img is None or self._img[0] is not self.m:
            self._img = None
            self._img = (self.m, _image_pairs(self.m))
        return self._img[1]

    def incidence(self, n: int):
        """(start [n + 1], entries [2p]): the pairs of each bubble in pair-list order (entry
        ``2q``: the bubble is pair q's i; ``2q + 1``: its j), for the threaded gathers
        (:mod:`foamlab.engine.parallel`); built once per list."""
        if self._inc is None or self._inc[0].shape[0] != n + 1:
            # int32 entries while they fit: half the memory, the build 10-20% faster (the
            # gathers measured within 5% of int64)
            p2 = 2 * self.n_pairs
            inc = np.empty(p2, np.int32 if p2 < 2**31 - 1 else np.int64)
            self._inc = _incidence(n, self.pi, self.pj, inc)
        return self._inc

    def owners(self, n: int, nblk: int):
        """The owner blocks of the threaded scatters (:mod:`foamlab.engine.parallel`), built
        once per list and ``nblk``: the pair list (sorted by i, i < j) cut into ``nblk``
        ranges of whole sum blocks (:data:`PAIR_BLOCK` pairs each; at most one owner per sum
        block), every cut moved back to the first pair of its bubble, so that owner c holds
        the bubbles ``[bb[c], bb[c+1])`` and exactly their pairs as i, ``[qq[c], qq[c+1])``,
        and its first sum block is ``sb[c]``. A pair whose j a later owner holds is a *cross*
        pair: ``xin`` lists them by j, in pair order; the bubbles that are the j of a cross
        pair (receivers) are ``recv`` (owner c's: ``recv[rstart[c]:rstart[c+1]]``), receiver
        r's cross pairs ``xin[estart[r]:estart[r+1]]``. None when the list does not allow
        it (not sorted by i, or a bubble with a whole sum block of pairs): the callers then
        run their serial kernels (the same bits)."""
        key = (n, int(nblk))
        if self._own is None or self._own[0] != key:
            self._own = None  # before the next is built
            self._scatter = None
            ok, *part = _owner_partition(n, self.pi, self.pj, int(nblk), PAIR_BLOCK)
            self._own = (key, tuple(part) if ok else None)
        return self._own[1]

    def scratch(self) -> np.ndarray:
        """A reusable float buffer of one value per listed pair (the gathers' pair terms)."""
        p = self.n_pairs
        if self._scratch is None or self._scratch.shape != (p,):
            self._scratch = None  # (one buffer at a time: freed before the next)
            self._scratch = np.empty(p)
        return self._scratch

    def build(self, x: np.ndarray, rad: np.ndarray, box: np.ndarray, tilt: float,
              wrap: bool = False) -> None:
        """Build from scratch for positions ``x`` as given (wrapped or not).

        With ``wrap=True`` the positions are first mapped into the primary cell, in place.
        """
        n, dim = x.shape
        box = np.asarray(box, dtype=np.float64)
        par = threaded(n, MIN_BUBBLES)
        if not par or not (math.isfinite(tilt) and np.isfinite(box).all()
                           and (box > 0).all()):
            check_finite_state(x, rad, box, tilt)
        if par:
            # the wrap, the fractional coordinates and the finite test of the positions and
            # radii in one pass, on threads (the serial passes took 3.2 ms of a 2D build at
            # N = 10^5 with the image counts and shifts below, 1.9 ms on two threads); a
            # state that fails the test raises here, with the list as it was
            xw = np.empty((n, dim))
            s = np.empty((n, dim))
            if not _wrap_frac_par(np.ascontiguousarray(x, dtype=np.float64),
                                  np.ascontiguousarray(rad, dtype=np.float64), box,
                                  float(tilt), xw, s):
                check_finite_state(x, rad, box, tilt)  # raises, naming what is not finite
        self._release()
        if not par:
            xw = wrap_positions(x, box, tilt)
        self.wrapped_any = False
        if wrap:
            self.wrapped_any = not np.array_equal(x, xw)
            x[:] = xw
            xw = x  # the same values: one copy less in memory during the scan
        rmax = float(rad.max()) if n else 0.0
        ncell = cell_grid(box, tilt, 2.0 * rmax + self.skin, n)
        if not par:
            s = np.empty_like(xw)
            _frac_range(xw, box, float(tilt), s, np.int64(0), n)
        cell_of, start, order = build_cells(s, ncell)
        self.cell_order = order  # particles in cell order: a space-filling-ish sort
        # the build's buffers: sized from the last build's count (the list changes little
        # between builds), 8 per bubble at the first; an overflow rebuilds, never truncates
        cap = self._cap if self._cap else max(8 * n, 16)
        if par:
            # each chunk's region is its share of cap, times the margin that the chunks'
            # spread needed before: the densest chunk holds more than its share, and an
            # overflow repeats the whole scan (3D N = 10^5: 4 of 17 builds before the margin
            # was kept); the pairs found do not depend on it
            cap_par = int(cap * self._chunk_margin)
            while True:
                count, pi, pj, m, need = _pairs_from_cells_par(
                    xw, s, rad, box, float(tilt), ncell, self.skin, cell_of, start, order,
                    cap_par)
                if not need:
                    break
                cap_par = int(need * 1.25) + 16  # a chunk overflowed: grow and rebuild
                self._chunk_margin = min(4.0, max(self._chunk_margin,
                                                  1.1 * need / max(count, 1)))
        else:
            while True:
                count, pi, pj, m = _pairs_from_cells(
                    xw, s, rad, box, float(tilt), ncell, self.skin, cell_of, start, order, cap
                )
                if count <= cap:
                    break
                cap = int(count * 1.25) + 16  # overflow: grow and rebuild (never truncate)
            # views of the scan's buffers (their slack, at most a quarter of the pairs, stays
            # allocated with the list): copying them out took 47 ms of a 3D build at N = 10^6,
            # and a copy held both at the build's peak
            pi, pj, m = pi[:count], pj[:count], m[:count]
        # the cells, kept for the re-sort that follows this build (:meth:`reorder`)
        self._sort_cells = (cell_of, ncell) if self.wants_sort(n, self.n_builds + 1) else None
        del s, cell_of, start
        self._cap = int(count * 1.25) + 1024
        if not wrap:
            # images of the given (unwrapped) positions: x = xw + H k  =>  m += k_i - k_j
            k = np.empty(x.shape, np.int64)
            moved = (_image_counts_par if par else _image_counts)(x, xw, box, float(tilt), k)
            del xw
            shift = _shift_images_par if threaded(count, MIN_PAIRS) else _shift_images
            if moved and not shift(m, k, pi, pj):
                raise DriftedState("pair image vector beyond int8: positions drifted more than "
                                   "100 boxes in one step; the integration step is far too "
                                   "large")
        self.pi, self.pj, self.m = pi, pj, m
        self._x_ref = x.copy()
        self._rad_ref = np.array(rad, dtype=np.float64, copy=True)
        self._box_ref = box.copy()
        self._tilt_ref = float(tilt)
        self._rmax_ref = rmax
        self.n_builds += 1
        self.version += 1

    def _release(self) -> None:
        """Drop the current list and everything derived from it, before a build allocates the
        next (one generation in memory at a time; an interrupted build leaves the list
        invalid, so the next :meth:`ensure` rebuilds)."""
        dim = self.m.shape[1]
        self._geom = None
        self._img = None
        self._inc = None
        self._own = None
        self._scatter = None
        self._scratch = None
        self._cells = None
        self._x_ref = None
        self._rad_ref = None
        self.version += 1
        self.pi = np.empty(0, np.int32)
        self.pj = np.empty(0, np.int32)
        self.m = np.empty((0, dim), np.int8)

    def shift_reference(self, n: int):
        """``(version, x_ref, rad_ref)``: the build's positions and radii, against which a
        caller that writes new positions may compute :func:`max_shift` in the same pass
        (the fused integrator loops) and hand it to :meth:`ensure` as ``shift=(version,
        value)``; None when no list of ``n`` bubbles is built."""
        if self._x_ref is None or self._x_ref.shape[0] != n:
            return None
        return self.version, self._x_ref, self._rad_ref

    def is_valid(self, x: np.ndarray, rad: np.ndarray, box: np.ndarray, tilt: float,
                 shift=None) -> bool:
        """Can any pair have come within contact without being listed?

        With F = H H_b^-1 the affine deformation since the build and s its smallest singular
        value, a listed-as-apart pair can touch only if
        ``2 max_i (|x_i - F x_ref_i| + growth_i) >= min(skin, s*(2 R_max + skin) - 2 R_max)``.
        In the build's box, that failing, the local test (:meth:`_local_valid`) decides.

        ``shift``: ``(version, max_shift(x, x_ref, rad, rad_ref))`` computed by the caller on
        these very ``x`` and ``rad`` (:meth:`shift_reference`); used where the box is the
        build's and the version is current, else the shift is computed here.
        """
        if self._x_ref is None or self._x_ref.shape != x.shape:
            return False
        box = np.asarray(box, dtype=np.float64)
        # (the bytes: box lengths are positive and finite, so equal bytes is equal values)
        if tilt == self._tilt_ref and box.tobytes() == self._box_ref.tobytes():
            budget = self.skin
            if shift is not None and shift[0] == self.version:
                shift = shift[1]
            else:
                shift = max_shift(x, self._x_ref, rad, self._rad_ref)
            if 2.0 * shift < budget:
                return True
            # the largest shift has reached half the skin: the list still holds while no
            # two bubbles near each other have shifted by the skin together
            return shift < budget and self._local_valid(x, rad)
        else:
            f = box_matrix(box, tilt) @ np.linalg.inv(box_matrix(self._box_ref, self._tilt_ref))
            smin = float(np.linalg.svd(f, compute_uv=False).min())
            rm = self._rmax_ref
            budget = min(self.skin, smin * (2.0 * rm + self.skin) - 2.0 * rm)
            if budget <= 0.0:
                return False
            x_aff = self._x_ref @ f.T
            shift = max_shift(x, x_aff, rad, self._rad_ref)
        return 2.0 * shift < budget

    def _local_valid(self, x: np.ndarray, rad: np.ndarray) -> bool:
        """The local test of :meth:`is_valid` (an unchanged box): ``m_i + m_j < skin`` for
        every two bubbles whose build positions are in cells at most 2 apart on a grid of
        cells at least ``2 R_max + skin`` wide (two bubbles further apart were at least two
        such cells apart, beyond contact while every ``m_i < skin``). The grid is a function
        of the list's reference state alone (its build positions, radius and box), so a
        resumed run decides as the uninterrupted one."""
        n = x.shape[0]
        if self._cells is None or self._cells[0] != self.version:
            box, tilt = self._box_ref, self._tilt_ref
            ncell = cell_grid(box, tilt, 2.0 * self._rmax_ref + self.skin, n)
            cell_of = np.empty(n, np.int32)  # (at most 4n cells: int32 to 5 * 10^8)
            if threaded(n, MIN_BUBBLES):  # (the same values: the build's threaded passes)
                xw = np.empty_like(self._x_ref)
                s = np.empty_like(xw)
                _wrap_frac_par(self._x_ref, self._rad_ref, box, tilt, xw, s)
                del xw
                _cell_of_par(s, ncell, cell_of)
            else:
                xw = wrap_positions(self._x_ref, box, tilt)
                s = np.empty_like(xw)
                _frac_range(xw, box, tilt, s, np.int64(0), n)
                del xw
                _cell_of_range(s, ncell, cell_of, 0, n)
            self._cells = (self.version, cell_of, ncell)
        _, cell_of, ncell = self._cells
        # ranges: each holds two floats a cell, at most 8 a bubble in all (a dilute foam has
        # up to 4 cells a bubble: then one range, the serial test)
        parts = min(threads(), 4 * n // max(1, int(np.prod(ncell))))
        if threaded(n, MIN_BUBBLES) and parts > 1:
            return bool(_local_shift_ok_par(x, self._x_ref, rad, self._rad_ref, cell_of,
                                            ncell, self.skin, parts))
        return bool(_local_shift_ok(x, self._x_ref, rad, self._rad_ref, cell_of, ncell,
                                    self.skin))

    def ensure(self, x: np.ndarray, rad: np.ndarray, box: np.ndarray, tilt: float,
               wrap: bool = False, shift=None) -> bool:
        """Rebuild if needed; returns True when it rebuilt (with ``wrap``, ``x`` was then
        mapped into the primary cell in place). ``shift``: as for :meth:`is_valid`."""
        if self.is_valid(x, rad, box, tilt, shift):
            return False
        self.build(x, rad, box, tilt, wrap=wrap)
        return True

    def wants_sort(self, n: int, builds: int | None = None) -> bool:
        """Reorder bubbles in memory by cell after this build? (every SORT_EVERY builds for
        large N: keeps the pair loop's memory access local as bubbles wander.) ``builds``:
        the build count to ask for (default: the builds so far)."""
        b = self.n_builds if builds is None else builds
        return n >= SORT_MIN_N and b % SORT_EVERY == 1

    def reorder(self, perm: np.ndarray, x: np.ndarray, rad: np.ndarray) -> bool:
        """After the build that :meth:`wants_sort` asked for, the bubbles were put in the
        build's cell order (new bubble k is old ``perm[k]``; ``x``, ``rad`` the permuted
        state): make the list the one a build of the permuted state gives, byte for byte,
        without scanning again (:func:`_reordered_pairs`). Counts as a build. Returns False
        (nothing done; then build) where the build's cells were not kept."""
        kept, self._sort_cells = self._sort_cells, None
        if kept is None or self._x_ref is None or len(perm) != self._x_ref.shape[0]:
            return False
        box, tilt = self._box_ref, self._tilt_ref
        if not np.array_equal(wrap_positions(x, box, tilt), x):
            return False  # a build would wrap again (a coordinate rounded onto the edge)
        cell_of, ncell = kept
        perm = np.asarray(perm, dtype=np.int64)
        inv = np.empty_like(perm)
        inv[perm] = np.arange(perm.shape[0], dtype=np.int64)
        p, dim = self.m.shape
        pi, pj, m = _pair_buffers(p, dim)
        if threaded(perm.shape[0], MIN_BUBBLES):
            _reordered_pairs_par(self.pi, self.pj, self.m, inv, cell_of[perm], ncell, pi, pj,
                                 m, min(threads(), 8))
        else:
            _reordered_pairs(self.pi, self.pj, self.m, inv, cell_of[perm], ncell, pi, pj, m,
                             np.zeros(perm.shape[0] + 1, np.int64))
        self._release()
        self.pi, self.pj, self.m = pi, pj, m
        self.cell_order = np.arange(perm.shape[0], dtype=np.int64)  # cells ascend now
        self.wrapped_any = False
        self._x_ref = np.array(x, dtype=np.float64, copy=True)
        self._rad_ref = np.array(rad, dtype=np.float64, copy=True)
        self.n_builds += 1  # (the box, tilt and R_max of the build stay the list's)
        self.version += 1
        return True

    def drop_particle(self, k: int) -> None:
        """Forget bubble k and renumber the rest (after a removal); stays valid."""
        self._sort_cells = None
        if self._x_ref is None:
            return
        self._img = None
        self._inc = None
        self._own = None
        self._scatter = None
        keep = (self.pi != k) & (self.pj != k)
        pi, pj = self.pi[keep], self.pj[keep]
        self.pi = (pi - (pi > k)).astype(np.int32)
        self.pj = (pj - (pj > k)).astype(np.int32)
        self.m = np.ascontiguousarray(self.m[keep])
        self._x_ref = np.delete(self._x_ref, k, axis=0)
        self._rad_ref = np.delete(self._rad_ref, k)
        self.version += 1

    # -- checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "nl_pi": self.pi, "nl_pj": self.pj, "nl_m": self.m,
            "nl_x_ref": self._x_ref, "nl_rad_ref": self._rad_ref, "nl_box_ref": self._box_ref,
            "nl_scalars": np.array([self._tilt_ref, self._rmax_ref, self.n_builds, self._cap],
                                   dtype=np.float64),
        }

    def load_state_dict(self, d: dict) -> None:
        self._img = None
        self._inc = None
        self._own = None
        self._scatter = None
        self.pi, self.pj, self.m = d["nl_pi"], d["nl_pj"], d["nl_m"]
        self._x_ref, self._rad_ref, self._box_ref = d["nl_x_ref"], d["nl_rad_ref"], d["nl_box_ref"]
        self.version += 1
        sc = d["nl_scalars"]
        self._tilt_ref, self._rmax_ref = float(sc[0]), float(sc[1])
        self.n_builds, self._cap = int(sc[2]), int(sc[3])


@njit(cache=True)
def _image_pairs(m):
    """The pairs (sorted indices, uint64) whose image vector is not zero: the pairs across
    the box's faces, which the pair loops correct after their loop over all pairs
    (:func:`_pair_geometry_range`). Two branch-free loops (a count, then a compaction that
    writes every index and advances only past an image pair): 1.8-1.9 ns a pair (10 ms for
    the 5.3 million pairs of 10^6 bubbles in 3D), against 2.9 for a loop that branched on
    each component."""
    p = np.uint64(m.shape[0])
    dim = m.shape[1]
    count = np.int64(0)
    for q in range(np.uint64(0), p):
        v = m[q, 0] | m[q, 1]
        if dim == 3:
            v = v | m[q, 2]
        count += np.int64(v != 0)
    img = np.empty(count + 1, np.uint64)  # (one more: the compaction's last write)
    k = np.uint64(0)
    for q in range(np.uint64(0), p):
        v = m[q, 0] | m[q, 1]
        if dim == 3:
            v = v | m[q, 2]
        img[k] = q
        k += np.uint64(v != 0)
    return img[:count]


@njit(cache=True)
def _pair_geometry_range(x, rad, pi, pj, m, img, box, tilt, r, d, s, lo, hi, base):
    """Pairs [lo, hi) of :func:`pair_geometry`, pair q written at ``q - base`` of r, d, s
    (``base`` = 0: the list's arrays; ``base = lo``: a strip's buffers). ``img``: the
    list's image pairs (:func:`_image_pairs`).

    The loop over all pairs leaves the image vector out: ``x_j - x_i + 0.0`` is exactly
    ``x_j - x_i + 0 lx + 0 sh`` (adding +0.0 turns a -0.0 into +0.0, as the zero terms
    did; LLVM keeps it, since it is no identity in IEEE arithmetic), and the image pairs
    (1-8 % of them) are then computed again with their images, the same expressions as
    before. The same bits, without the three int8 loads, conversions and four multiplies
    per pair: 1.10-1.15x faster fused elastic passes (2D and 3D, N = 10^4 and 10^5,
    docs/benchmarks.md)."""
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    sh = tilt * ly
    lo = np.uint64(lo)
    hi = np.uint64(hi)
    base = np.uint64(base)
    if dim == 2:
        for q in range(lo, hi):  # unsigned: no wraparound
            # unsigned bubble indices (no wraparound tests): 1.4x faster in 2D (in 3D they
            # measured 0.8-1.0x, and stay signed there)
            i = np.uint64(pi[q])
            j = np.uint64(pj[q])
            rx = x[j, 0] - x[i, 0] + 0.0
            ry = x[j, 1] - x[i, 1] + 0.0
            k = q - base
            r[k, 0] = rx
            r[k, 1] = ry
            d[k] = math.sqrt(rx * rx + ry * ry)
            s[k] = rad[i] + rad[j]
    else:
        for q in range(lo, hi):
            i = pi[q]
            j = pj[q]
            rx = x[j, 0] - x[i, 0] + 0.0
            ry = x[j, 1] - x[i, 1] + 0.0
            rz = x[j, 2] - x[i, 2] + 0.0
            k = q - base
            r[k, 0] = rx
            r[k, 1] = ry
            r[k, 2] = rz
            d[k] = math.sqrt(rx * rx + ry * ry + rz * rz)
            s[k] = rad[i] + rad[j]
    # the image pairs of [lo, hi), again with their images
    u = np.searchsorted(img, lo)
    while u < img.shape[0] and img[u] < hi:
        q = img[u]
        i = pi[q]
        j = pj[q]
        rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
        ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
        k = q - base
        r[k, 0] = rx
        r[k, 1] = ry
        if dim == 3:
            rz = x[j, 2] - x[i, 2] + m[q, 2] * box[2]
            r[k, 2] = rz
            d[k] = math.sqrt(rx * rx + ry * ry + rz * rz)
        else:
            d[k] = math.sqrt(rx * rx + ry * ry)
        u += 1


@njit(cache=True)
def pair_geometry(x, rad, pi, pj, m, box, tilt, r, d, s, img=None):
    """For every listed pair: r_ij [p, dim], d = |r_ij| [p], s = R_i + R_j [p] (in place).

    Computed once per right-hand-side evaluation and shared by the effects that need it.
    ``img``: the list's image pairs (:attr:`PairList.images`; found here when None).
    """
    imgs = _image_pairs(m) if img is None else img
    _pair_geometry_range(x, rad, pi, pj, m, imgs, box, tilt, r, d, s, np.uint64(0),
                         np.uint64(pi.shape[0]), np.uint64(0))


GEOMETRY_BLOCK = 8192  # pairs per iteration of the threaded pair geometry (the speed only)


@njit(parallel=True, cache=True)
def _pair_geometry_par(x, rad, pi, pj, m, box, tilt, r, d, s, img=None):
    """:func:`pair_geometry` on threads, in blocks of GEOMETRY_BLOCK pairs, each the serial
    loop (the same values; one pair per prange iteration measured 1.5x the serial loop's
    work in 2D, N = 10^5)."""
    p = pi.shape[0]
    imgs = _image_pairs(m) if img is None else img
    for b in prange((p + GEOMETRY_BLOCK - 1) // GEOMETRY_BLOCK):
        _pair_geometry_range(x, rad, pi, pj, m, imgs, box, tilt, r, d, s,
                             np.uint64(b * GEOMETRY_BLOCK),
                             np.uint64(min(p, (b + 1) * GEOMETRY_BLOCK)), np.uint64(0))


@njit(cache=True)
def pair_vectors(x, pi, pj, m, box, tilt):
    """r_ij = x_j - x_i + H m for every listed pair; returns [p, dim]."""
    p = pi.shape[0]
    dim = x.shape[1]
    out = np.empty((p, dim))
    for q in range(p):
        i = pi[q]
        j = pj[q]
        out[q, 0] = x[j, 0] - x[i, 0] + m[q, 0] * box[0] + m[q, 1] * tilt * box[1]
        out[q, 1] = x[j, 1] - x[i, 1] + m[q, 1] * box[1]
        if dim == 3:
            out[q, 2] = x[j, 2] - x[i, 2] + m[q, 2] * box[2]
    return out


def contact_pairs(positions, radii, box, tilt: float = 0.0):
    """All touching pairs (d < R_i + R_j), found with a cell list.

    Returns ``(pairs [m, 2] int64 with i < j, r_ij [m, dim] float64)``. Does not modify inputs.
    """
    x = np.array(positions, dtype=np.float64, copy=True)
    rad = np.asarray(radii, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    nl = PairList(skin=max(1e-12, 1e-9 * float(box.min())))
    nl.build(x, rad, box, tilt)
    r = pair_vectors(x, nl.pi, nl.pj, nl.m, box, float(tilt))
    d = np.sqrt((r**2).sum(axis=1))
    keep = d < rad[nl.pi] + rad[nl.pj]
    pairs = np.stack([nl.pi[keep], nl.pj[keep]], axis=1).astype(np.int64)
    order = np.lexsort((pairs[:, 1], pairs[:, 0])) if len(pairs) else np.arange(0)
    return pairs[order], r[keep][order]
