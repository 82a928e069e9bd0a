"""After the build that asks for a re-sort, the bubbles are put in cell order and the list is
renumbered into the one a build of the re-sorted state gives (``PairList.reorder``), without
a second scan: compared here byte for byte with that build, on every kind of grid the scan
has (orthogonal, sheared, an axis of fewer than 3 cells, the threaded build), and in whole
runs against the second build it replaced."""

import hashlib

import numba
import numpy as np
import pytest

from foamlab.engine import neighbors as nb
from foamlab.engine.parallel import use_threads

from .helpers import random_foam


def same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


CASES = [(2, 3000, 0.0, None), (3, 2000, 0.0, None), (2, 3000, 0.3, None),
         (3, 600, 0.0, (1.0, 1.0, 0.08)), (2, 9000, 0.0, "threads"), (3, 9000, 0.0, "threads"),
         (3, 4000, 0.0, "big")]


@pytest.mark.parametrize("dim,n,tilt,special", CASES,
                         ids=["2d", "3d", "2d-sheared", "3d-thin-axis", "2d-threaded",
                              "3d-threaded", "3d-big-bubbles"])
def test_reorder_gives_the_build_of_the_sorted_state(monkeypatch, dim, n, tilt, special):
    monkeypatch.setattr(nb, "SORT_MIN_N", 100)
    threads = 1
    if special == "threads":
        if numba.config.NUMBA_NUM_THREADS < 2:
            pytest.skip("one thread here: the threaded build is tested where there are two")
        monkeypatch.setattr(nb, "MIN_BUBBLES", 1000)
        threads = 2
    x, rad, box = random_foam(dim, n, seed=5)
    if special == "big":
        rad[::400] *= 3.0  # rows of 50-100 pairs: the sort's keys are sized by the longest
    if isinstance(special, tuple):
        box = box * np.array(special)  # a thin slab: fewer than 3 cells across z
        x = x * np.array(special)
    skin = 0.3
    pl = nb.PairList(skin)
    pl.n_builds = nb.SORT_EVERY  # the next build is one that a re-sort follows
    with use_threads(threads):
        pl.build(x, rad, box, tilt, wrap=True)
        assert pl.wants_sort(n)
        perm = pl.cell_order.copy()
        xs, rs = np.ascontiguousarray(x[perm]), rad[perm].copy()
        builds = pl.n_builds
        assert pl.reorder(perm, xs, rs)
        fresh = nb.PairList(skin)
        fresh.build(xs.copy(), rs, box, tilt, wrap=True)
    if isinstance(special, tuple):
        assert fresh._sort_cells[1].min() == 1  # the thin axis is scanned whole
    if special == "big":
        rows = np.bincount(fresh.pi, minlength=n)
        assert rows.max() >= 40 and fresh._sort_cells[1].min() >= 3
    assert pl.n_builds == builds + 1
    for a, b in ((pl.pi, fresh.pi), (pl.pj, fresh.pj), (pl.m, fresh.m)):
        assert same(a, b)
    assert np.array_equal(pl.cell_order, fresh.cell_order)  # the identity: cells ascend
    assert same(pl._x_ref, xs) and same(pl._rad_ref, rs)
    assert pl.is_valid(xs, rs, box, tilt)
    # only once, and only right after such a build
    assert not pl.reorder(perm, xs, rs)


def _run_hash(monkeypatch, reorder: bool, dim: int) -> tuple[str, int]:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_engine import _sim

    if not reorder:
        monkeypatch.setattr(nb.PairList, "reorder", lambda self, *a: False)
    sim, dyn = _sim(5000, dim, 0.9 if dim == 2 else 0.72)
    for _ in range(150):
        sim.integrator.step(dyn, sim.state)
    st = sim.state
    h = hashlib.sha1(st.x.tobytes() + st.rad.tobytes() + st.ids.tobytes()
                     + sim.pairs.pi.tobytes() + sim.pairs.m.tobytes()).hexdigest()
    monkeypatch.undo()
    return h, sim.pairs.n_builds


@pytest.mark.parametrize("dim", [2, 3])
def test_runs_with_the_reorder_are_the_runs_with_the_second_build(monkeypatch, dim):
    """N = 5000 (re-sorted after builds 1 and 11): the same bytes either way."""
    with_reorder = _run_hash(monkeypatch, True, dim)
    with_build = _run_hash(monkeypatch, False, dim)
    assert with_reorder[1] > nb.SORT_EVERY + 1  # a re-sort inside the run
    assert with_reorder == with_build


@pytest.mark.parametrize("dim,n,tilt,special", CASES,
                         ids=["2d", "3d", "2d-sheared", "3d-thin-axis", "2d-threaded",
                              "3d-threaded", "3d-big-bubbles"])
def test_threaded_renumbering_is_the_serial_one(monkeypatch, dim, n, tilt, special):
    """The renumbering on threads (the pairs in ranges, counted a row each, placed where the
    serial scatter puts them, rows sorted in blocks) writes the serial kernel's list byte for
    byte, for any number of ranges, on every kind of grid; ranges that do not divide the
    pairs, and more ranges than threads."""
    monkeypatch.setattr(nb, "SORT_MIN_N", 100)
    x, rad, box = random_foam(dim, n, seed=5)
    if special == "big":
        rad[::400] *= 3.0
    if isinstance(special, tuple):
        box = box * np.array(special)
        x = x * np.array(special)
    pl = nb.PairList(0.3)
    pl.n_builds = nb.SORT_EVERY
    pl.build(x, rad, box, tilt, wrap=True)
    cell_of, ncell = pl._sort_cells
    perm = np.asarray(pl.cell_order, dtype=np.int64)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(n, dtype=np.int64)
    p, d = pl.m.shape
    want = [np.full(p, -5, np.int32), np.full(p, -5, np.int32), np.full((p, d), 9, np.int8)]
    nb._reordered_pairs(pl.pi, pl.pj, pl.m, inv, cell_of[perm], ncell, *want,
                        np.zeros(n + 1, np.int64))
    assert (want[0][1:] >= want[0][:-1]).all() and (want[0] < want[1]).all()
    for parts in (1, 2, 3, 8):
        got = [np.full(p, -5, np.int32), np.full(p, -5, np.int32), np.full((p, d), 9, np.int8)]
        nb._reordered_pairs_par(pl.pi, pl.pj, pl.m, inv, cell_of[perm], ncell, *got, parts)
        for a, b in zip(got, want, strict=True):
            assert same(a, b), parts
