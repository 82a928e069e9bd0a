"""The fast pair-list scan for orthogonal boxes (``_scan_bubble_wrapped``) gives the general
scan's list byte for byte: the same pairs, in the same order, with the same images, and the
same count and partial output when its region of the buffers is too small."""

import numpy as np
import pytest
from numba import njit

from foamlab.engine import neighbors as nb
from foamlab.engine.geometry import brute_force_contacts


@njit(cache=True)
def _scan_all(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, cap, lo, hi, wrapped):
    """Every bubble through ``_scan_bubble_wrapped`` (``wrapped``) or the general
    ``_scan_bubble`` into [lo, hi) of cap-sized buffers (filled with -7 / 9 before)."""
    n, dim = x.shape
    pi = np.full(cap, -7, np.int32)
    pj = np.full(cap, -7, np.int32)
    m = np.full((cap, dim), 9, np.int8)
    rmax, crmax = nb._cell_rmax(rad, cell_of, start.shape[0] - 1)
    count = np.int64(0)
    for i in range(n):
        if wrapped:
            count = nb._scan_bubble_wrapped(i, x, s, rad, box, ncell, skin, rmax, crmax,
                                            cell_of, start, order, pi, pj, m, count, lo, hi)
        else:
            count = nb._scan_bubble(i, x, s, rad, box, tilt, ncell, skin, crmax, cell_of,
                                    start, order, pi, pj, m, count, lo, hi)
    return count, pi, pj, m


def _general_scan(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, cap, lo, hi):
    return _scan_all(x, s, rad, box, tilt, ncell, skin, cell_of, start, order, cap, lo, hi,
                     False)


def _wrapped_scan(x, s, rad, box, ncell, skin, cell_of, start, order, cap, lo, hi):
    return _scan_all(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap, lo, hi,
                     True)


def _foam(dim, n, phi, rng, spread=0.35):
    """A random polydisperse packing (overlaps allowed) of n bubbles at packing fraction phi
    in a non-cubic orthogonal box."""
    rad = rng.uniform(1.0 - spread, 1.0 + spread, n) ** 1.5
    rad[rng.integers(n)] *= 2.2  # one large bubble: cells sized by it
    vol = (np.pi * rad**2).sum() if dim == 2 else (4.0 / 3.0 * np.pi * rad**3).sum()
    aspect = np.array([1.0, 1.3, 0.8][:dim])
    side = (vol / phi / aspect.prod()) ** (1.0 / dim)
    box = side * aspect
    x = rng.random((n, dim)) * box
    return x, rad, box


def _grid(x, rad, box, skin):
    """The build's cell grid and cell lists (as PairList.build makes them, tilt 0)."""
    dim = x.shape[1]
    cutoff = 2.0 * rad.max() + skin
    ncell = np.clip(np.floor(box / cutoff), 1, 2.0**40).astype(np.int64)
    ncell[ncell < 3] = 1
    if dim == 2:
        ncell = np.array([ncell[0], ncell[1], 1], np.int64)
    s = np.clip(x / box, 0.0, np.nextafter(1.0, 0.0))
    cell_of, start, order = nb.build_cells(s, ncell)
    return ncell, s, cell_of, start, order


def _same(a, b):
    c = a[0]
    assert b[0] == c
    for k in (1, 2, 3):
        assert np.array_equal(a[k], b[k]), k


@pytest.mark.parametrize("dim,n,phi", [(2, 900, 0.9), (2, 400, 0.5), (3, 1500, 0.72),
                                       (3, 700, 0.4)])
@pytest.mark.parametrize("sort", [False, True])
def test_wrapped_scan_equals_general_scan_byte_for_byte(dim, n, phi, sort, rng):
    x, rad, box = _foam(dim, n, phi, rng)
    skin = 0.5
    if sort:  # bubbles in memory by cell, as the engine keeps them (most cells skip the search)
        ncell, s, cell_of, start, order = _grid(x, rad, box, skin)
        x, rad = x[order].copy(), rad[order].copy()
    ncell, s, cell_of, start, order = _grid(x, rad, box, skin)
    assert nb._wrapped_grid(x, 0.0, ncell)
    cap = 20 * n
    ref = _general_scan(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap, 0, cap)
    got = _wrapped_scan(x, s, rad, box, ncell, skin, cell_of, start, order, cap, 0, cap)
    _same(ref, got)
    c = ref[0]
    assert c > n  # a real list
    # and it is the list: every pair within R_i + R_j + skin, once, i < j
    pairs = {(int(i), int(j)) for i, j in zip(got[1][:c], got[2][:c], strict=True)}
    assert len(pairs) == c
    assert all(i < j for i, j in pairs)
    want, _ = brute_force_contacts(x, rad, box, extra=skin)
    assert {(int(a), int(b)) for a, b in want} == pairs
    # the production build takes the fast scan here and returns the same list
    pl = nb.PairList(skin)
    pl.build(x, rad, box, 0.0, wrap=False)
    assert np.array_equal(pl.pi, ref[1][:c]) and np.array_equal(pl.pj, ref[2][:c])
    assert np.array_equal(pl.m, ref[3][:c])


@pytest.mark.parametrize("dim", [2, 3])
def test_wrapped_scan_overflow_and_regions_match(dim, rng):
    """A region [lo, hi) too small for the pairs: the same count (beyond the region) and the
    same partial output as the general scan, nothing written outside the region."""
    n = 600 if dim == 2 else 1500
    x, rad, box = _foam(dim, n, 0.8, rng)
    skin = 0.4
    ncell, s, cell_of, start, order = _grid(x, rad, box, skin)
    assert nb._wrapped_grid(x, 0.0, ncell)
    cap = 20 * n
    full = _general_scan(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap, 0, cap)
    for lo, hi in [(0, full[0] // 3), (17, 17 + full[0] // 2), (5, 5 + full[0] - 1)]:
        ref = _general_scan(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap, lo,
                            hi)
        got = _wrapped_scan(x, s, rad, box, ncell, skin, cell_of, start, order, cap, lo, hi)
        _same(ref, got)
        assert got[0] == full[0] > hi - lo
        assert (got[1][:lo] == -7).all() and (got[1][hi:] == -7).all()


def test_wrapped_grid_only_where_it_applies():
    x3 = np.zeros((4, 3))
    x2 = np.zeros((4, 2))
    assert nb._wrapped_grid(x3, 0.0, np.array([3, 4, 5]))
    assert not nb._wrapped_grid(x3, 0.0, np.array([3, 4, 1]))
    assert not nb._wrapped_grid(x3, 0.1, np.array([3, 4, 5]))
    assert nb._wrapped_grid(x2, 0.0, np.array([3, 3, 1]))
    assert not nb._wrapped_grid(x2, 0.0, np.array([1, 3, 1]))
    assert not nb._wrapped_grid(x2, -0.2, np.array([5, 5, 1]))


@pytest.mark.parametrize("dim", [2, 3])
def test_threaded_build_with_fast_scan_equals_serial(dim, rng):
    """The chunked threaded build calls the fast scan too: the same list as the serial build."""
    from foamlab.engine.parallel import use_threads

    n = 6000
    x, rad, box = _foam(dim, n, 0.8, rng)
    skin = 0.5
    ncell, s, cell_of, start, order = _grid(x, rad, box, skin)
    assert nb._wrapped_grid(x, 0.0, ncell)
    cap = 12 * n
    ser = nb._pairs_from_cells(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap)
    with use_threads(2):
        par = nb._pairs_from_cells_par(x, s, rad, box, 0.0, ncell, skin, cell_of, start,
                                       order, cap)
    c = ser[0]
    assert par[4] == 0 and par[0] == c
    for k in (1, 2, 3):
        assert np.array_equal(par[k], ser[k][:c])
    ref = _general_scan(x, s, rad, box, 0.0, ncell, skin, cell_of, start, order, cap, 0, cap)
    for k in (1, 2, 3):
        assert np.array_equal(ser[k][:c], ref[k][:c])


def _wrap_reference(x, box, tilt):
    """The array form that :func:`wrap_positions` had (the same operations, numpy)."""
    x = np.array(x, dtype=np.float64, copy=True)
    if x.shape[1] == 3:
        x[:, 2] -= box[2] * np.floor(x[:, 2] / box[2])
    ky = np.floor(x[:, 1] / box[1])
    x[:, 1] -= ky * box[1]
    x[:, 0] -= ky * tilt * box[1]
    x[:, 0] -= box[0] * np.floor((x[:, 0] - tilt * x[:, 1]) / box[0])
    return x


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("tilt", [0.0, 0.37, -1.4])
def test_wrap_and_image_counts_match_their_array_forms(dim, tilt, rng):
    """The one-pass wrap gives the array form's bits; the image counts are the integers of
    the linear solve that they replaced, and shifting the images makes the list's pair
    vectors those of the unwrapped positions."""
    from foamlab.engine.geometry import wrap_positions

    box = np.array([3.0, 2.5, 4.0][:dim])
    x = (rng.random((500, dim)) - 0.5) * box * 9.0  # up to 4-5 boxes out
    x[:5] = 0.0
    x[5, 0] = -0.0
    x[6] = box * 2.0  # exactly on a boundary
    xw = wrap_positions(x, box, tilt)
    ref = _wrap_reference(x, box, tilt)
    assert np.array_equal(xw.view(np.int64), ref.view(np.int64))
    k = np.empty(x.shape, np.int64)
    moved = nb._image_counts(x, xw, box, tilt, k)
    want = np.rint(np.linalg.solve(nb.box_matrix(box, tilt), (x - xw).T).T).astype(np.int64)
    assert moved and np.array_equal(k, want)
    assert not nb._image_counts(xw, xw, box, tilt, k) and not k.any()
    # the list of the unwrapped positions: its pair vectors are the wrapped ones' minimum
    # images (the image shift is right)
    rad = np.full(500, 0.12)
    pl = nb.PairList(0.2)
    pl.build(x, rad, box, tilt, wrap=False)
    assert pl.n_pairs > 0
    r = nb.pair_vectors(x, pl.pi, pl.pj, pl.m, box, tilt)
    from foamlab.engine.geometry import minimum_image_array

    np.testing.assert_allclose(r, minimum_image_array(xw[pl.pj] - xw[pl.pi], box, tilt),
                               atol=1e-9)
