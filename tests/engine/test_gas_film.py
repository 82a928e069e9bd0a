"""Gas-film effect: two-bubble exchange against an ODE solution, removal, conservation, and
'an effect not listed costs nothing'."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import foamlab
from foamlab.engine.effects import elastic as elastic_module
from foamlab.engine.geometry import volume_of
from foamlab.engine.laws import contact_area

from .helpers import explicit_scene, reference_contact_area


def test_contact_area_is_the_chord_and_the_disk():
    # equal disks at distance d: chord 2 sqrt(R^2 - d^2/4)
    assert contact_area(1.2, 1.0, 1.0, 2) == pytest.approx(2 * math.sqrt(1 - 0.36))
    assert contact_area(1.2, 1.0, 1.0, 3) == pytest.approx(math.pi * (1 - 0.36))
    assert contact_area(2.0, 1.0, 1.0, 2) == 0.0
    # a centre inside the other bubble: h^2 = min(R)^2
    assert contact_area(0.5, 1.0, 0.3, 2) == pytest.approx(0.6)
    # symmetric in i, j
    assert contact_area(1.1, 0.7, 0.5, 3) == pytest.approx(contact_area(1.1, 0.5, 0.7, 3))


@pytest.mark.parametrize("dim", [2, 3])
def test_two_bubbles_exchange_gas_as_the_ode_says_then_the_small_one_vanishes(dim):
    r1, r2 = 0.04, 0.06
    d = 0.07  # stays in contact to the end: sqrt(R1^2 + R2^2) > d
    box = [1.0] * dim
    pos = [[0.5] * dim, [0.5 + d] + [0.5] * (dim - 1)]
    eps = 1.0
    r_in = 0.5 * (r1 + r2)
    k = eps * r_in**2
    sc = explicit_scene(box, pos, [r1, r2], [{"effects": ["gas_film"], "until": {"t_star": 50}}],
                        physics={"epsilon": eps, "r_min": 0.1},
                        integrator={"method": "pc2", "tol": 1e-9},
                        output={"series_dt_star": 0.01, "snapshots": 2})
    res = foamlab.run(sc)
    c = math.pi if dim == 2 else 4 * math.pi / 3

    def rad(v):
        return (max(v, 0.0) / c) ** (1 / dim)

    def rhs(t, v):
        a, b = rad(v[0]), rad(v[1])
        f = k * reference_contact_area(d, a, b, dim) * (1 / b - 1 / a)
        return [f, -f]

    v0 = volume_of(np.array([r1, r2]), dim)
    # compare while both bubbles exist
    alive = res.series["N"] == 2
    t = res.series["t"][alive]
    sol = solve_ivp(rhs, (0, t[-1]), v0, t_eval=t, rtol=1e-12, atol=1e-16, method="DOP853")
    r_small = np.array([rad(v) for v in sol.y[0]])
    # mean radius of the two = (R1 + R2)/2
    r_mean_expected = 0.5 * (r_small + np.array([rad(v) for v in sol.y[1]]))
    np.testing.assert_allclose(res.series["mean_R"][alive], r_mean_expected, rtol=1e-6)
    assert r_small[-1] < 0.6 * r1  # it really shrank
    # the removal happens when the ODE says R_small reaches r_min <R_in>
    def vanish(t, v):
        return rad(v[0]) - 0.1 * r_in

    vanish.terminal = True
    ev = solve_ivp(rhs, (0, 100), v0, events=vanish, rtol=1e-12, atol=1e-16, method="DOP853")
    t_vanish = ev.t_events[0][0]
    t_gone = res.series["t"][res.series["N"] == 1][0]
    assert t[-1] <= t_vanish <= t_gone + 1e-9
    # then the small one is removed and the big one holds all the gas
    assert res.series["N"][-1] == 1
    total = v0.sum()
    assert abs(res.series["total_gas"][-1] - total) <= 1e-14 * total
    assert np.all(np.abs(res.series["total_gas"] - total) <= 1e-14 * total)
    final = res.snapshots[-1]
    assert final["radii"][0] == pytest.approx(rad(total), rel=1e-12)
    assert res.summary["removed"] == 1


def test_gas_only_stage_leaves_positions_unchanged_and_never_calls_the_force_kernel(
        monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("the elastic kernel ran in a gas-only stage")

    for kernel in ("scaled_elastic_forces", "elastic_forces"):
        monkeypatch.setattr(elastic_module, kernel, forbidden)
    sc = {"n": 60, "phi": 0.92, "seed": 5, "physics": {"epsilon": 0.05},
          "stages": [{"effects": ["gas_film"], "until": {"t_star": 2}}],
          "output": {"series_dt_star": 0.5, "snapshots": 2}}
    res = foamlab.run(sc)
    first, last = res.snapshots[0], res.snapshots[-1]
    keep = np.isin(first["ids"], last["ids"])
    assert np.array_equal(first["positions"][keep], last["positions"])
    assert not np.array_equal(first["radii"][keep], last["radii"])


def test_elastic_only_stage_never_touches_volumes():
    sc = {"n": 60, "phi": 0.92, "seed": 5,
          "stages": [{"effects": ["elastic"], "until": {"t": 5}}],
          "output": {"snapshots": 2}}
    res = foamlab.run(sc)
    assert np.array_equal(res.snapshots[0]["radii"], res.snapshots[-1]["radii"])
    assert not np.array_equal(res.snapshots[0]["positions"], res.snapshots[-1]["positions"])


def _film_skip_loop(d, s, pi, pj, rad, k_film, dim, dv, jhi=None):
    """The film fluxes as a plain loop that skips pairs out of contact and vanished bubbles:
    the reference order of additions."""
    for q in range(len(pi)):
        i, j = int(pi[q]), int(pj[q])
        if d[q] >= s[q] or rad[i] <= 0.0 or rad[j] <= 0.0:
            continue
        flux = k_film * contact_area(d[q], rad[i], rad[j], dim) * (1.0 / rad[j] - 1.0 / rad[i])
        dv[i] += flux
        if jhi is None or j < jhi:
            dv[j] -= flux


@pytest.mark.parametrize("dim", [2, 3])
def test_film_strips_give_the_skip_loops_bits(dim):
    """The strip kernel (touching pairs listed first, then their fluxes) adds the same terms
    in the same order as a loop that skips: byte for byte, across strip ends, with vanished
    bubbles (radius 0) and coincident centres, and with an owner's bound on j."""
    from foamlab.engine.effects import gas_film as gf

    from .helpers import random_foam

    x, rad, box, pl = random_foam(dim, 1500, seed=11, skin=0.3)
    rad = rad.copy()
    rad[[3, 77, 400]] = 0.0
    p = pl.n_pairs
    assert p > 3 * gf.FILM_STRIP and p % gf.FILM_STRIP != 0
    r, d, s = pl.geometry(x, rad, box, 0.0)
    d = d.copy()
    d[5] = 0.0  # coincident centres: a centre inside the other bubble
    rng = np.random.default_rng(2)
    start = rng.normal(size=len(x))
    a, b = start.copy(), start.copy()
    gf.film_rates(d, s, pl.pi, pl.pj, rad, 0.7, dim, a)
    _film_skip_loop(d, s, pl.pi, pl.pj, rad, 0.7, dim, b)
    assert a.tobytes() == b.tobytes()
    lo, hi, jhi = 100, p - 37, len(x) // 2
    a, b = start.copy(), start.copy()
    gf._film_range(d, s, pl.pi, pl.pj, rad, 0.7, dim, a, lo, hi, np.uint64(jhi))
    _film_skip_loop(d[lo:hi], s[lo:hi], pl.pi[lo:hi], pl.pj[lo:hi], rad, 0.7, dim, b, jhi)
    assert a.tobytes() == b.tobytes()


def test_film_strips_keep_a_nan_distance_as_the_skip_loop_does():
    from foamlab.engine.effects import gas_film as gf

    from .helpers import random_foam

    x, rad, box, pl = random_foam(2, 1500, seed=12, skin=0.3)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    d = d.copy()
    d[[10, 900]] = np.nan
    a, b = np.zeros(len(x)), np.zeros(len(x))
    gf.film_rates(d, s, pl.pi, pl.pj, rad, 0.7, 2, a)
    _film_skip_loop(d, s, pl.pi, pl.pj, rad, 0.7, 2, b)
    assert np.isnan(a).any() and a.tobytes() == b.tobytes()
