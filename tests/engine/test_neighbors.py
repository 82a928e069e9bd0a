"""The cell/Verlet pair list finds exactly the brute-force contacts, in every geometry."""

import numpy as np
import pytest

from foamlab.engine.geometry import brute_force_contacts, minimum_image_array
from foamlab.engine.neighbors import PairList, contact_pairs, pair_vectors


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
