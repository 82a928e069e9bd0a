"""The cell/Verlet pair list finds exactly the brute-force contacts, in every geometry."""

import numpy as np
import pytest

from foamlab.engine.geometry import brute_force_contacts, minimum_image_array
from foamlab.engine.neighbors import PairList, contact_pairs, max_shift, pair_vectors


def _sorted(p, r):
    o = np.lexsort((p[:, 1], p[:, 0]))
    return p[o], r[o]


@pytest.mark.parametrize("dim", [2, 3])
def test_contacts_equal_brute_force_over_many_random_systems(dim, rng):
    for _ in range(150):
        n = int(rng.integers(1, 60))
        box = rng.uniform(0.3, 2.0, dim)
        # radii from tiny to a quarter of the box: many systems have < 3 cells per side
        rad = rng.uniform(0.005, 0.25, n) * box.min() * rng.uniform(0.1, 1.0)
        x = rng.uniform(-2.0, 3.0, (n, dim))  # unwrapped positions, periodic images
        tilt = float(rng.uniform(-0.5, 0.5)) if rng.random() < 0.5 else 0.0
        p, r = contact_pairs(x, rad, box, tilt)
        pb, rb = _sorted(*brute_force_contacts(x, rad, box, tilt))
        assert np.array_equal(p, pb)
        np.testing.assert_allclose(r, rb, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_tiny_systems_and_tiny_boxes(dim, n, rng):
    for _ in range(30):
        box = np.full(dim, 1.0)
        rad = rng.uniform(0.05, 0.24, n)  # bubbles far larger than a third of the box
        x = rng.uniform(0, 1, (n, dim))
        p, r = contact_pairs(x, rad, box)
        pb, rb = _sorted(*brute_force_contacts(x, rad, box))
        assert np.array_equal(p, pb)


def test_contact_through_periodic_image_is_found():
    box = np.array([1.0, 1.0])
    x = np.array([[0.01, 0.5], [0.99, 0.5]])
    rad = np.array([0.02, 0.02])
    p, r = contact_pairs(x, rad, box)
    assert p.tolist() == [[0, 1]]
    np.testing.assert_allclose(r[0], [-0.02, 0.0], atol=1e-14)


def test_lees_edwards_image_across_y_boundary():
    box = np.array([1.0, 1.0])
    tilt = 0.3
    # j sits just above the top boundary of i's image shifted by tilt*Ly
    x = np.array([[0.5, 0.99], [0.5 - 0.3 + 0.01, 0.01]])
    rad = np.array([0.02, 0.02])
    p, r = contact_pairs(x, rad, box, tilt)
    assert p.tolist() == [[0, 1]]
    np.testing.assert_allclose(r[0], [0.01, 0.02], atol=1e-12)
    np.testing.assert_allclose(r[0], minimum_image_array(x[1:] - x[:1], box, tilt)[0])


@pytest.mark.parametrize("dim", [2, 3])
def test_list_stays_complete_while_bubbles_move_grow_and_box_deforms(dim, rng):
    """ensure() must rebuild before any contact is missed (displacement + growth + strain)."""
    n = 80
    box = np.full(dim, 1.0)
    rad = rng.uniform(0.03, 0.06, n)
    x = rng.uniform(0, 1, (n, dim))
    pl = PairList(skin=0.02)
    tilt = 0.0
    for step in range(300):
        x += rng.normal(0, 0.002, x.shape)
        rad *= 1 + rng.uniform(0, 0.002, n)
        box = box * (1 - 0.0005)
        tilt += 0.002
        pl.ensure(x, rad, box, tilt, wrap=(step % 7 == 0))
        r = pair_vectors(x, pl.pi, pl.pj, pl.m, box, tilt)
        d = np.sqrt((r**2).sum(1))
        touching = d < rad[pl.pi] + rad[pl.pj]
        listed = {(int(a), int(b)) for a, b in zip(pl.pi[touching], pl.pj[touching], strict=True)}
        pb, _ = brute_force_contacts(x, rad, box, tilt)
        assert listed == {(int(a), int(b)) for a, b in pb}, f"step {step}"
    assert pl.n_builds > 1


@pytest.mark.parametrize("dim", [2, 3])
def test_list_outlives_half_the_skin_only_where_no_two_near_bubbles_shifted(dim, rng):
    """In a fixed box the list is kept past a largest shift of half the skin while no two
    bubbles near each other shifted by the skin together (the local test of is_valid), and
    it never misses a contact: a few fast bubbles among slow ones, growing radii."""
    n = 80 if dim == 2 else 240
    box = np.full(dim, 1.0)
    rad = rng.uniform(0.03, 0.06, n) * (1.0 if dim == 2 else 0.8)
    x = rng.uniform(0, 1, (n, dim))
    fast = rng.random(n) < 0.05
    pl = PairList(skin=0.02)
    pl.ensure(x, rad, box, 0.0)
    kept_past_half = 0
    for step in range(400):
        x += rng.normal(0, 0.0005, x.shape) + np.where(fast[:, None],
                                                       rng.normal(0, 0.003, x.shape), 0.0)
        rad *= 1 + rng.uniform(0, 0.0005, n)
        half = 2.0 * max_shift(x, pl._x_ref, rad, pl._rad_ref) >= pl.skin
        rebuilt = pl.ensure(x, rad, box, 0.0, wrap=(step % 7 == 0))
        kept_past_half += half and not rebuilt
        r = pair_vectors(x, pl.pi, pl.pj, pl.m, box, 0.0)
        d = np.sqrt((r**2).sum(1))
        touching = d < rad[pl.pi] + rad[pl.pj]
        listed = {(int(a), int(b)) for a, b in zip(pl.pi[touching], pl.pj[touching], strict=True)}
        pb, _ = brute_force_contacts(x, rad, box, 0.0)
        assert listed == {(int(a), int(b)) for a, b in pb}, f"step {step}"
    assert kept_past_half > 20
    assert pl.n_builds > 1


@pytest.mark.parametrize("dim", [2, 3])
def test_local_test_rebuilds_for_two_near_bubbles_and_not_for_two_far_ones(dim):
    """Two bubbles that each shift by 0.6 skins: a rebuild when they are neighbours moving
    towards each other (the list then holds their new contact), none when they are far
    apart; past half the skin, a position that is not finite rebuilds."""
    g = 10
    axes = np.meshgrid(*[np.arange(g) + 0.5] * dim, indexing="ij")
    x0 = np.stack([a.ravel() for a in axes], axis=1) * 1.0
    n = x0.shape[0]
    box = np.full(dim, float(g))
    rad = np.full(n, 0.3)  # gaps of 0.4 between neighbours
    skin = 0.3
    for near in (True, False):
        pl = PairList(skin=skin)
        x = x0.copy()
        pl.ensure(x, rad, box, 0.0)
        assert pl.n_pairs == 0  # no two bubbles within R_i + R_j + skin
        a, b = 0, (1 if near else n // 2 + g // 2)  # neighbours along the last axis, or far
        x[a, -1] += 0.6 * skin
        x[b, -1] -= 0.6 * skin if near else -0.6 * skin
        rebuilt = pl.ensure(x, rad, box, 0.0)
        assert rebuilt == near
        if near:  # now within R_i + R_j + skin
            assert (0, 1) in {(int(i), int(j)) for i, j in zip(pl.pi, pl.pj, strict=True)}
    pl = PairList(skin=skin)
    x = x0.copy()
    pl.ensure(x, rad, box, 0.0)
    x[3, 0] += 0.6 * skin
    assert pl.is_valid(x, rad, box, 0.0)
    x[7, 1] = np.nan
    assert not pl.is_valid(x, rad, box, 0.0)


@pytest.mark.parametrize("tilt", [0.0, 0.35])
def test_local_test_cells_are_the_same_on_threads(monkeypatch, rng, tilt):
    """The local test's grid of the build positions, wrapped and assigned on threads, is
    the serial one (a sheared box, positions on the box's edges too), and so is its
    decision."""
    from foamlab.engine import neighbors as nb
    from foamlab.engine.parallel import use_threads

    n, dim = 3000, 3
    box = np.full(dim, 12.0)
    rad = rng.uniform(0.3, 0.5, n)
    x = rng.uniform(-3, 15, (n, dim))  # not wrapped: the grid is of the wrapped positions
    x[:3] = 0.0
    x[3:6] = box
    x[6, 1] = -box[1]
    moved = x + rng.normal(0, 0.02, x.shape)
    moved[17] += 0.17  # one bubble past half the skin (0.29), not the skin
    found = []
    for threads, minimum in ((1, 10**9), (2, 1)):
        monkeypatch.setattr(nb, "MIN_BUBBLES", minimum)
        pl = PairList(skin=0.5)
        with use_threads(threads):
            pl.build(x.copy(), rad, box, tilt)
            assert 2 * max_shift(moved, pl._x_ref, rad, pl._rad_ref) >= pl.skin
            found.append((pl.is_valid(moved, rad, box, tilt), pl._cells[1].copy()))
    assert found[0][0] and found[1][0]
    assert np.array_equal(found[0][1], found[1][1])
    assert len(np.unique(found[0][1])) > 27  # more than one cell's neighbourhood


@pytest.mark.parametrize("dim", [2, 3])
def test_threaded_local_test_answers_as_the_serial_one(dim, monkeypatch, rng):
    """The local test on threads (the bubbles in parts, each with its own cells' two largest
    shifts and hot bubbles, then merged) gives the serial answer for every partition: near
    pairs that reach the skin together, far ones that do not, a hot bubble alone in its cell,
    too many hot bubbles, a shift that is not finite; and PairList takes it on threads."""
    from foamlab.engine import neighbors as nb
    from foamlab.engine.parallel import use_threads

    n = 2000 if dim == 2 else 3000
    box = np.full(dim, 20.0 if dim == 2 else 10.0)
    rad = rng.uniform(0.15, 0.3, n)
    skin = 0.4
    pl = PairList(skin=skin)
    x = rng.uniform(0, 1, (n, dim)) * box
    pl.build(x.copy(), rad, box, 0.0)
    pl._local_valid(x, rad)  # the grid of the build positions
    _, cell_of, ncell = pl._cells
    assert np.prod(ncell) > 5**dim  # cells beyond one neighbourhood
    answers = {True: 0, False: 0}
    calls = []
    real = nb._local_shift_ok_par

    def spy(*a):
        calls.append(a[-1])
        return real(*a)

    for trial in range(60):
        moved = x + rng.normal(0, 0.01, x.shape)
        grow = rad * (1 + rng.uniform(0, 0.01, n))
        kind = trial % 6
        k = rng.integers(n, size=2 + trial % 5)
        if kind == 1:  # a few bubbles far past half the skin, anywhere
            moved[k] += 0.3 * skin
        elif kind == 2:  # two in one cell both past half the skin
            i = int(rng.integers(n))
            j = int(np.flatnonzero(cell_of == cell_of[i])[-1])
            moved[[i, j], 0] += rng.uniform(0.5, 0.55) * skin
        elif kind == 3:  # more hot bubbles than the cap
            moved[rng.permutation(n)[: max(64, n // 32) + 1]] += 0.51 * skin
        elif kind == 4:  # not finite
            moved[int(rng.integers(n)), -1] = np.nan if trial % 2 else np.inf
        elif kind == 5:  # one hot bubble, nothing near it
            moved[k[0]] += 0.9 * skin
        want = nb._local_shift_ok(moved, pl._x_ref, grow, pl._rad_ref, cell_of, ncell, skin)
        for parts in (1, 2, 3, 7):
            got = nb._local_shift_ok_par(moved, pl._x_ref, grow, pl._rad_ref, cell_of, ncell,
                                         skin, parts)
            assert got == want, (trial, parts)
        answers[bool(want)] += 1
        with monkeypatch.context() as mp, use_threads(2):
            mp.setattr(nb, "MIN_BUBBLES", 1)
            mp.setattr(nb, "_local_shift_ok_par", spy)
            assert pl._local_valid(moved, grow) == want
        assert calls == [2] * (trial + 1)  # PairList took the threaded test, on 2 parts
    assert answers[True] >= 10 and answers[False] >= 10


def test_threaded_local_test_keeps_the_cap_on_hot_bubbles(rng):
    """More hot bubbles (past half the skin) than the cap, each far from the others: no two
    reach the skin together, yet the list is rebuilt (the serial rule), on threads too; one
    fewer than the cap keeps it."""
    from foamlab.engine import neighbors as nb

    g = 30  # cells of width 1 a side, about two bubbles a cell
    n = 2000
    box = np.full(2, float(g))
    rad = np.full(n, 0.3)
    skin = 0.4
    x = rng.uniform(0, g, (n, 2))
    pl = PairList(skin=skin)
    pl.build(x.copy(), rad, box, 0.0)
    pl._local_valid(x, rad)
    _, cell_of, ncell = pl._cells
    assert tuple(ncell[:2]) == (g, g)
    cap = max(64, n // 32)
    # one bubble in each of the cells 3 apart along both axes (100 cells)
    lattice = {int(a + g * b) for a in range(0, g, 3) for b in range(0, g, 3)}
    picks = [int(np.flatnonzero(cell_of == c)[0]) for c in sorted(lattice)
             if (cell_of == c).any()]
    assert len(picks) > cap
    for count, want in ((cap + 1, False), (cap, True)):
        moved = x.copy()
        moved[picks[:count], 0] += 0.51 * skin
        assert nb._local_shift_ok(moved, pl._x_ref, rad, pl._rad_ref, cell_of, ncell,
                                  skin) == want
        for parts in (1, 2, 5):
            assert nb._local_shift_ok_par(moved, pl._x_ref, rad, pl._rad_ref, cell_of, ncell,
                                          skin, parts) == want


def test_threaded_local_test_leaves_a_dilute_foam_to_the_serial_one(monkeypatch, rng):
    """The threaded local test holds two floats a cell for each range. Where the foam has
    more than two cells a bubble (dilute), that would outgrow the foam: one range, the
    serial test, the same answer."""
    from foamlab.engine import neighbors as nb
    from foamlab.engine.parallel import use_threads

    n = 500
    box = np.full(2, 60.0)  # cells of width 1: 3600 cells, 7 a bubble
    rad = np.full(n, 0.3)
    x = rng.uniform(0, 60, (n, 2))
    pl = PairList(skin=0.4)
    pl.build(x.copy(), rad, box, 0.0)
    moved = x.copy()
    moved[:3, 0] += 0.25
    calls = []
    monkeypatch.setattr(nb, "MIN_BUBBLES", 1)
    monkeypatch.setattr(nb, "_local_shift_ok_par", lambda *a: calls.append(a) or True)
    with use_threads(2):
        assert pl.is_valid(moved, rad, box, 0.0)
        assert np.prod(pl._cells[2]) > 2 * n
    assert calls == []
