"""The threaded scatters over owner blocks (:meth:`PairList.owners`): the partition holds what
the kernels rely on (checked against a brute-force reading of the pair list), and the
elastic forces and energy and the film rates come out with the serial kernels' bits for any
number of owners, with bubbles in cell order (few cross pairs) or in random order (most pairs
cross), coincident centres, pairs out of contact and starting values already in the arrays;
a list that is not sorted by i falls back to the serial kernels."""

import numba
import numpy as np
import pytest

from foamlab.engine import neighbors as nb
from foamlab.engine.effects import elastic as el
from foamlab.engine.effects import gas_film as gf
from foamlab.engine.parallel import PAIR_BLOCK, n_blocks, use_threads

from .helpers import random_foam

THREADS = max(2, min(3, numba.config.NUMBA_NUM_THREADS))


def _foam(dim, n, ordered, tilt=0.0):
    x, rad, box, pl = random_foam(dim, n, seed=9, skin=0.3, tilt=tilt)
    if ordered:  # the bubbles in cell order, as the engine keeps large foams
        perm = pl.cell_order
        x, rad = np.ascontiguousarray(x[perm]), rad[perm].copy()
        pl = nb.PairList(pl.skin)
        pl.build(x, rad, box, tilt, wrap=True)
    return x, rad, box, pl


@pytest.fixture(scope="module", params=[(2, 40000, True, 0.0), (2, 40000, False, 0.2),
                                        (3, 16000, True, 0.0)],
                ids=["2d-cell-order", "2d-random-order-sheared", "3d-cell-order"])
def system(request):
    dim, n, ordered, tilt = request.param
    x, rad, box, pl = _foam(dim, n, ordered, tilt)
    assert n_blocks(pl.n_pairs, PAIR_BLOCK) >= 3
    return dim, x, rad, box, tilt, pl


@pytest.mark.parametrize("nblk", [2, 3, 7])
def test_partition_matches_a_brute_force_reading(system, nblk):
    dim, x, rad, box, tilt, pl = system
    n, pi, pj = len(rad), pl.pi, pl.pj
    bb, qq, sb, rstart, recv, estart, xin = pl.owners(n, nblk)
    k = len(bb) - 1
    assert k == min(nblk, n_blocks(pl.n_pairs, PAIR_BLOCK))
    assert bb[0] == 0 and bb[-1] == n and qq[0] == 0 and qq[-1] == pl.n_pairs
    assert (np.diff(bb) > 0).all() and (np.diff(sb) > 0).all()
    owner = np.searchsorted(bb, np.arange(n), side="right") - 1
    for c in range(k):
        mine = np.flatnonzero((pi >= bb[c]) & (pi < bb[c + 1]))
        assert mine.size == qq[c + 1] - qq[c] and (mine == np.arange(qq[c], qq[c + 1])).all()
        assert 0 <= sb[c] * PAIR_BLOCK - qq[c] < PAIR_BLOCK  # the head: part of one block
    cross = np.flatnonzero(owner[pj] != owner[pi])
    assert (owner[pj[cross]] > owner[pi[cross]]).all()
    want = cross[np.lexsort((cross, pj[cross]))]  # by j, then in pair order
    assert np.array_equal(np.asarray(xin, np.int64), want)
    got_j = np.repeat(recv, np.diff(estart))
    assert np.array_equal(got_j, pj[want]) and (np.diff(recv) > 0).all()
    for c in range(k):  # every owner's receivers are its own bubbles
        assert ((recv[rstart[c]:rstart[c + 1]] >= bb[c])
                & (recv[rstart[c]:rstart[c + 1]] < bb[c + 1])).all()


def _with_pathologies(x, rad, box, tilt, pl):
    """A coincident pair (kept in the list) in the middle of the list, and a bubble of
    radius zero (the film passes skip its pairs)."""
    x, rad = x.copy(), rad.copy()
    rad[len(rad) // 3] = 0.0
    q = pl.n_pairs // 2
    i, j = int(pl.pi[q]), int(pl.pj[q])
    x[j] = x[i]
    pl2 = nb.PairList(pl.skin)
    pl2.build(x, rad, box, tilt, wrap=True)
    return x, rad, pl2


@pytest.mark.parametrize("nblk", [2, 5])
def test_owner_scatters_give_the_serial_bits(system, nblk, monkeypatch):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread here")
    dim, x, rad, box, tilt, pl = system
    monkeypatch.setattr(el, "MIN_PAIRS", 1)
    monkeypatch.setattr(gf, "MIN_PAIRS", 1)
    monkeypatch.setattr(el, "owner_count", lambda p, k: nblk)
    monkeypatch.setattr(gf, "owner_count", lambda p, k: nblk)
    x, rad, pl = _with_pathologies(x, rad, box, tilt, pl)
    p = pl.n_pairs
    r, d, s = np.empty((p, dim)), np.empty(p), np.empty(p)
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, tilt, r, d, s)
    assert (d == 0.0).any() and (d >= s).any()
    rng = np.random.default_rng(1)
    f0, v0 = rng.normal(size=x.shape), rng.normal(size=len(rad))
    f_ser, g_ser, v_ser = f0.copy(), f0.copy(), v0.copy()
    e_ser = el.scaled_elastic_forces(r, d, s, pl.pi, pl.pj, 1.3, 0.7, f_ser)
    e_fus = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, tilt, 1.3, 0.7, g_ser)
    gf.film_rates(d, s, pl.pi, pl.pj, rad, 0.4, dim, v_ser)
    h_ser, w_ser = f0.copy(), v0.copy()
    e_ff = el.fused_elastic_film(x, rad, pl.pi, pl.pj, pl.m, box, tilt, 1.3, 0.7, 0.4, h_ser,
                                 w_ser)
    assert e_ser == e_fus and f_ser.tobytes() == g_ser.tobytes()
    assert e_ff == e_ser and h_ser.tobytes() == f_ser.tobytes()
    assert w_ser.tobytes() == v_ser.tobytes()
    with use_threads(THREADS):
        f_par, g_par, v_par = f0.copy(), f0.copy(), v0.copy()
        h_par, w_par = f0.copy(), v0.copy()
        e_par = el.elastic_forces_auto(r, d, s, pl, 1.3, 0.7, f_par)
        e_fpar = el.fused_elastic_threaded(x, rad, pl, box, tilt, 1.3, 0.7, g_par)
        gf.film_rates_auto(d, s, pl, rad, 0.4, dim, v_par)
        e_ffpar = el.fused_elastic_film_threaded(x, rad, pl, box, tilt, 1.3, 0.7, 0.4, h_par,
                                                 w_par)
    assert pl.owners(len(rad), nblk) is not None  # the owner path ran
    assert e_par == e_ser and e_fpar == e_ser and e_ffpar == e_ser
    assert f_par.tobytes() == f_ser.tobytes() and g_par.tobytes() == f_ser.tobytes()
    assert h_par.tobytes() == f_ser.tobytes()
    assert v_par.tobytes() == v_ser.tobytes() and w_par.tobytes() == v_ser.tobytes()


def test_a_list_not_sorted_by_i_takes_the_serial_kernels(monkeypatch):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread here")
    monkeypatch.setattr(el, "MIN_PAIRS", 1)
    monkeypatch.setattr(gf, "MIN_PAIRS", 1)
    x, rad, box, pl = _foam(2, 40000, True)
    rev = np.arange(pl.n_pairs)[::-1]
    pl.pi, pl.pj, pl.m = pl.pi[rev].copy(), pl.pj[rev].copy(), pl.m[rev].copy()
    assert pl.owners(len(rad), 3) is None
    out_ser, out_par = np.zeros_like(x), np.zeros_like(x)
    e_ser = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, 1.0, 1.0, out_ser)
    with use_threads(THREADS):
        e_par = el.fused_elastic_threaded(x, rad, pl, box, 0.0, 1.0, 1.0, out_par)
    assert e_par == e_ser and out_par.tobytes() == out_ser.tobytes()


def test_partition_is_rebuilt_with_the_list():
    x, rad, box, pl = _foam(2, 40000, True)
    a = pl.owners(len(rad), 3)
    assert pl.owners(len(rad), 3) is a  # cached for the list
    pl.drop_particle(5)
    b = pl.owners(len(rad) - 1, 3)
    assert b is not a and b[0][-1] == len(rad) - 1
