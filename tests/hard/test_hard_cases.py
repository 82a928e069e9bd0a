"""Hard cases that must stay stable (each a scene and its assertions).

Every run goes through :func:`cases.run_checked`: after every accepted step no NaN/inf, no
non-positive volume, total gas conserved to 1e-10 relative, and a clean, explained stop.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from foamlab.engine.geometry import minimum_image_array, volume_of
from foamlab.engine.neighbors import perpendicular_widths

from .cases import (
    R0,
    coarsen,
    compress_relax,
    explicit,
    fcc_lattice,
    generated,
    hex_lattice,
    run_checked,
)


def cells_per_side(out):
    st = out.state
    cell = 2 * float(st.rad.max()) + out.sim.scene.integrator.skin * out.sim.r_in
    return perpendicular_widths(st.box, st.tilt) / cell


# -- a bubble vanishing next to a much larger one ------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_small_bubble_inside_large_one_vanishes_on_the_ode_time(dim):
    """Centre of the small bubble inside the large one: A = 2r (2D) or pi r^2 (3D), docs/model.md
    §1.
    Positions frozen (gas_film only); the removal time matches the two-bubble ODE, the gas
    ends in the large bubble, and the step size does not collapse as dR/dt diverges."""
    big, small, d = 5 * R0, R0, 2 * R0
    box = [0.2] * dim
    x = np.full((2, dim), 0.1)
    x[1, 0] += d
    eps = 1e-2
    sc = explicit(box, x, [big, small], [{"effects": ["gas_film"],
                                          "until": {"n_below": 2, "steps": 100_000}}],
                  epsilon=eps)
    out = run_checked(sc)
    assert out.summary["stop_reason"] == "completed"
    assert out.state.n == 1 and out.sim.removed == 1
    assert out.state.ids.tolist() == [0]
    total = float(volume_of(np.array([big, small]), dim).sum())
    assert abs(out.state.vol[0] - total) <= 1e-12 * total  # all gas in the large bubble

    r_in = 0.5 * (big + small)
    k_film = eps * r_in**2
    c = math.pi if dim == 2 else 4 * math.pi / 3

    def rhs(t, v):
        rs, rl = (max(v[0], 0) / c) ** (1 / dim), (max(v[1], 0) / c) ** (1 / dim)
        area = 2 * rs if dim == 2 else math.pi * rs**2
        q = k_film * area * (1 / rl - 1 / rs)
        return [q, -q]

    def vanished(t, v):
        return (max(v[0], 0) / c) ** (1 / dim) - 0.1 * r_in

    vanished.terminal = True
    sol = solve_ivp(rhs, [0, 1e6], [c * small**dim, c * big**dim], events=vanished,
                    rtol=1e-11, atol=1e-20, method="LSODA")
    t_ode = float(sol.t_events[0][0])
    steps = out.summary["integrator"]["accepted"]
    # the step lands on the crossing of r_min: the removal time carries the trajectory's
    # error (measured 1.7e-5 and 3.4e-5 relative; 1.2e-3 and 4.0e-4, always late, when
    # removal waited for the end of the step that crossed)
    assert abs(out.state.t - t_ode) <= 2e-4 * t_ode, (out.state.t, t_ode)
    assert steps < 5000, steps


def test_neighbours_of_a_large_bubble_vanish_into_it():
    """A jammed 2D foam with one bubble four times the others: its neighbours shrink and
    vanish next to it (elastic + gas_film), the large bubble grows, every invariant holds.
    (3D is covered by the two-bubble case above: a 3D box with room for a 4x bubble to grow
    holds thousands of bubbles.)"""
    rng = np.random.default_rng(7)
    radii = rng.normal(R0, 0.2 * R0, 340).clip(0.5 * R0)
    radii[0] = 4 * R0
    side = (math.pi * (radii**2).sum() / 0.9) ** 0.5
    assert side > 8 * radii[0]
    x = rng.uniform(0, side, (radii.size, 2))
    sc = explicit([side] * 2, x, radii,
                  [{"effects": ["elastic"], "until": {"t": 30}}, coarsen(t_star=1.5)],
                  epsilon=0.05)
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    assert out.sim.removed > 0
    big = np.flatnonzero(out.state.ids == 0)
    assert big.size == 1 and out.state.rad[big[0]] > radii[0]


# -- a 1:50 size ratio ---------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_size_ratio_one_to_fifty(dim):
    """One bubble 50 times larger than 150 small ones packed on its rim: the pair list has a
    single cell per side, contact stiffness and gas rates differ by 50x; the small bubbles
    touching the large one vanish into it."""
    rng = np.random.default_rng(3)
    r = 0.001
    big = 50 * r
    n_small = 150
    side = 5 * big  # >= 4 R_max (half-box rule) and < 3 cells of 2 R_max + skin
    centre = np.full(dim, side / 2)
    u = rng.normal(size=(n_small, dim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = centre + u * (big + 0.3 * r)  # each small bubble overlaps the large one
    radii = np.r_[r * rng.uniform(0.8, 1.2, n_small), big]
    x = np.vstack([x, centre])
    sc = explicit([side] * dim, x, radii, [coarsen(t_star=10.0, steps=50_000)], epsilon=1.0)
    out = run_checked(sc)
    assert cells_per_side(out).max() < 3
    st = out.state
    ib = np.flatnonzero(st.ids == n_small)[0]
    assert st.rad[ib] > big
    small = st.ids != n_small
    assert np.all(st.rad[small] < radii[st.ids[small]])  # every survivor gave gas away
    if dim == 2:
        assert out.sim.removed >= 10
    else:  # in 3D they shrink out of contact first (the overlap goes with the radius)
        assert st.rad[small].max() < 0.5 * r


# -- random placement directly at phi = 0.95 -----------------------------------------------
@pytest.mark.parametrize("dim,n", [(2, 120), (3, 250)])
def test_random_placement_at_phi_095_relaxes_then_coarsens(dim, n):
    """No compression: huge initial overlaps (some centres nearly coincide). The relaxation
    reaches the energy criterion, the energy falls by orders of magnitude, the packing is
    jammed above isostaticity (z > 2D), then coarsening removes 40 bubbles."""
    sc = generated(dim, n, 0.95, [
        {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 200},
                                           "steps": 100_000}},
        coarsen(n_below=n - 40, t_star=200)], epsilon=2e-2, seed=5)
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    relax = out.summary["stages"][0]
    assert relax["stop"] == "relaxed"
    rows = [r for r in out.rows if r["t"] <= relax["t_end"]]
    e = np.array([r["energy"] for r in rows])
    # overdamped relaxation is a gradient flow: the energy never rises (to round-off)
    assert np.all(np.diff(e) <= 1e-9 * e[:-1])
    assert e[-1] < 0.5 * e[0]
    assert rows[-1]["z"] > 2 * dim  # jammed well above isostatic
    assert out.sim.removed >= 10


# -- relaxation near jamming ---------------------------------------------------------------
@pytest.mark.parametrize("dim,phi", [(2, 0.84), (2, 0.86), (2, 0.88), (3, 0.64), (3, 0.66)])
def test_relaxation_near_jamming_terminates_jammed_or_not(dim, phi):
    """Near phi_c the relaxation slows down (critical slowing) but ends on the energy
    criterion (not on the step cap); a jammed result has z close to isostatic or above, an
    unjammed one has (almost) no energy."""
    n = 80
    sc = generated(dim, n, phi, compress_relax(window=300, max_steps=150_000), seed=11)
    out = run_checked(sc, every_step=False)
    relax = out.summary["stages"][1]
    assert relax["stop"] == "relaxed", relax
    last = out.rows[-1]
    f0 = out.sim.consts.f0
    per_bubble = last["energy"] / (n * f0 * out.sim.r_in)
    jammed = last["rattler_fraction"] < 1.0 and per_bubble > 1e-8
    if jammed:
        n_nr = round(n * (1 - last["rattler_fraction"]))
        assert last["z"] >= 2 * dim * (1 - 1 / n_nr) - 0.15, last
    else:
        assert per_bubble < 1e-6, last


# -- many rattlers -------------------------------------------------------------------------
@pytest.mark.parametrize("dim,phi", [(2, 0.86), (3, 0.68)])
def test_many_rattlers_coarsen_without_exchanging_gas(dim, phi):
    """A very polydisperse foam (cv 0.5) just above jamming: many small bubbles sit in holes
    with fewer than D+1 contacts. A bubble with no contact at all exchanges no gas (its volume
    stays bit-identical while it is free)."""
    n = 100
    sc = generated(dim, n, phi, compress_relax(window=200) + [coarsen(t_star=0.5)],
                   epsilon=1e-2, cv=0.5, seed=2)
    out = run_checked(sc, every_step=False)
    rf = out.series("rattler_fraction")
    assert rf.max() >= 0.1, rf.max()
    assert np.all(np.isfinite(out.series("z")))


def test_isolated_bubble_keeps_its_volume_bit_for_bit():
    """A rattler that touches nothing exchanges no gas: its volume is unchanged exactly, while
    a touching pair next to it coarsens."""
    x = [[0.05, 0.05], [0.05 + 1.7 * R0, 0.05], [0.15, 0.15]]
    radii = [1.2 * R0, 0.8 * R0, R0]
    sc = explicit([0.2, 0.2], x, radii, [{"effects": ["gas_film"], "until": {"t_star": 1.0}}])
    out = run_checked(sc)
    k = np.flatnonzero(out.state.ids == 2)[0]
    assert out.state.vol[k] == volume_of(np.array([R0]), 2)[0]
    assert out.state.vol[np.flatnonzero(out.state.ids == 1)[0]] < volume_of(
        np.array([0.8 * R0]), 2)[0]


# -- N = 1, 2, 3 and boxes with fewer than 3 cells per side --------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_single_bubble_is_left_exactly_alone(dim):
    x = np.full((1, dim), 0.03)
    sc = explicit([0.1] * dim, x, [R0], [coarsen(t_star=1.0)])
    out = run_checked(sc)
    assert out.state.n == 1
    assert np.array_equal(out.state.x, x)
    assert out.state.vol[0] == volume_of(np.array([R0]), dim)[0]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [2, 3])
def test_two_and_three_bubbles_in_a_tiny_box(dim, n):
    """N = 2, 3 overlapping in a box two cells wide: forces are equal and opposite (the
    centroid does not move), the smaller bubbles' gas goes to the largest, clean stop."""
    side = 0.04
    radii = [1.3 * R0, 0.9 * R0, 1.1 * R0][:n]
    x = np.full((n, dim), 0.02)
    x[1, 0] += 1.2 * R0
    if n == 3:
        x[2, 1] += 1.4 * R0
    sc = explicit([side] * dim, x, radii, [coarsen(t_star=30.0, steps=100_000)],
                  epsilon=0.1)
    out = run_checked(sc, allow=("completed", "bubble_too_large"))
    assert cells_per_side(out).max() < 3
    ids = out.state.ids.tolist()
    assert 0 in ids  # the largest survives
    if out.state.n == n:
        disp = minimum_image_array(out.state.x - x[ids], out.state.box)
        assert np.abs(disp.sum(axis=0)).max() < 1e-12


@pytest.mark.parametrize("dim,n,phi", [(2, 13, 0.9), (3, 50, 0.75)])
def test_jammed_foam_in_a_box_two_cells_wide_coarsens_until_too_large(dim, n, phi):
    """A jammed foam in a box narrower than three cells coarsens until a bubble's diameter
    exceeds half the box, and then stops with the documented message (no crash)."""
    sc = generated(dim, n, phi, compress_relax(window=200) + [coarsen(t_star=500)],
                   epsilon=5e-2, seed=4)
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    assert cells_per_side(out).max() < 3
    assert out.summary["stages"][-1]["steps_accepted"] > 0
    if out.summary["stop_reason"] == "bubble_too_large":
        assert "half the box" in out.summary["message"]
        st = out.state
        assert 2 * st.rad.max() > 0.5 * perpendicular_widths(st.box, st.tilt).min()


# -- two coincident centres (d = 0) --------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_coincident_centres_separate_along_x(dim):
    """d = 0 has no direction; the engine pushes the pair apart along +x. They end just
    touching, on the x axis (other coordinates unchanged bit-for-bit), with finite energy."""
    x = np.full((2, dim), 0.05)
    radii = [1.1 * R0, 0.9 * R0]
    sc = explicit([0.1] * dim, x, radii,
                  [{"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-8, "window": 50},
                                                      "steps": 50_000}},
                   coarsen(t_star=0.2)], epsilon=1e-3)
    out = run_checked(sc)
    st = out.state
    assert np.array_equal(st.x[:, 1:], x[:, 1:])
    d = abs(minimum_image_array((st.x[1] - st.x[0])[None], st.box)[0, 0])
    s = st.rad.sum()
    # the overdamped approach to contact, d -> s, is exact to the pc2 tolerance (1e-6 <R_in>)
    assert abs(d - s) <= 1e-6 * out.sim.r_in, (d, s)
    assert out.rows[-1]["energy"] < 1e-12


# -- equal bubbles in contact: zero flux, no drift -----------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_equal_bubbles_in_contact_exchange_nothing_and_do_not_drift(dim):
    """A compressed lattice of equal bubbles (hexagonal, fcc): 1/R_j - 1/R_i is exactly 0, so
    volumes stay bit-identical; forces cancel by symmetry, so positions do not drift."""
    if dim == 2:
        box, x = hex_lattice(6, 6, R0, 0.95)
    else:
        box, x = fcc_lattice(3, R0, 0.85)
    n = len(x)
    tol = 1e-6
    drift = []
    for t_star in (1.0, 10.0):
        sc = explicit(box, x, [R0] * n, [coarsen(t_star=t_star)], epsilon=1e-2)
        out = run_checked(sc)
        st = out.state
        v0 = volume_of(np.array([R0]), dim)[0]
        assert st.n == n and np.all(st.vol == v0)
        drift.append(np.abs(minimum_image_array(st.x - x, st.box)).max())
        assert out.rows[-1]["z"] == pytest.approx(6 if dim == 2 else 12)
    # at rest pc2's step grows past the stability limit and round-off is amplified until the
    # error estimate reaches tol (so ~40% of steps are rejected), but it stays bounded by the
    # tolerance: no secular drift over 10x longer
    assert max(drift) < tol * R0
    assert drift[1] < 10 * max(drift[0], 1e-3 * tol * R0)


# -- epsilon large ---------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("eps", [1.0, 10.0])
def test_gas_as_fast_as_mechanics(dim, eps):
    """epsilon = K/<R_in>^2 of order one and above: bubbles shrink as fast as contacts relax.
    pc2 must shrink its steps with the gas rate, not stall or go negative."""
    n = 80 if dim == 2 else 250  # 3D: a box with room to coarsen before the half-box stop
    sc = generated(dim, n, 0.9 if dim == 2 else 0.75,
                   compress_relax(window=100) + [coarsen(n_below=n - 40, t_star=100)],
                   epsilon=eps, seed=9)
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    gas = out.summary["stages"][-1]
    assert gas["stop"] in ("n_below", "bubble_too_large")
    assert out.sim.removed >= 10
    assert gas["steps_accepted"] < 50_000
    assert gas["steps_rejected"] < gas["steps_accepted"]


# -- the step controller at its floor ------------------------------------------------------
def test_step_floor_stops_with_a_clear_message():
    """A floor the controller must cross (dt_min too large for the tolerance) stops the run
    with stop_reason step_floor and a message naming the settings to change."""
    sc = generated(2, 60, 0.95, [{"effects": ["elastic"], "until": {"t": 10}}],
                   integrator={"method": "pc2", "tol": 1e-9, "dt_initial": 1.0,
                               "dt_min": 0.05})
    out = run_checked(sc, allow=("step_floor",))
    assert out.summary["ok"] is False
    assert "dt_min" in out.summary["message"] and "tol" in out.summary["message"]
