"""Gas-bulk effect: mean-field exchange through the liquid, dV_i/dt = K_b a_i (1/R_m - 1/R_i),
against its formula (free surfaces with contacts), an ODE for isolated bubbles, and gas
conservation with removals."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import foamlab
from foamlab.engine.dynamics import StageDynamics
from foamlab.engine.effects import Constants, build_effects
from foamlab.engine.geometry import volume_of
from foamlab.engine.neighbors import PairList

from .helpers import explicit_scene, reference_contact_area


@pytest.mark.parametrize("dim", [2, 3])
def test_rates_are_the_mean_field_formula_with_free_surfaces(dim, rng):
    n = 30
    box = np.ones(dim)
    rad = rng.uniform(0.05, 0.12, n) * (0.6 if dim == 2 else 1.0)
    x = rng.uniform(0.0, 1.0, (n, dim))
    k_b = 0.7
    consts = Constants(dim=dim, r_in=float(rad.mean()), f0=1.0, mu0=1.0, epsilon=1.0,
                       k_film=1.0, r_min=0.1, gas_bulk_ratio=k_b)
    dyn = StageDynamics(build_effects(["gas_bulk"], consts), PairList(0.01), consts.mu0)
    dv = np.zeros(n)
    dyn.evaluate(0.0, x, rad, box, 0.0, np.zeros_like(x), dv)
    # reference: full surface minus contact areas (brute force over minimum images), >= 0
    surface = 2 * math.pi * rad if dim == 2 else 4 * math.pi * rad**2
    free = surface.copy()
    touching = 0
    for i in range(n):
        for j in range(i + 1, n):
            r = x[j] - x[i]
            r -= np.round(r / box) * box
            a = reference_contact_area(float(np.sqrt((r * r).sum())), rad[i], rad[j], dim)
            touching += a > 0
            free[i] -= a
            free[j] -= a
    free = np.maximum(free, 0.0)
    assert touching > 3
    inv_rm = (free / rad).sum() / free.sum()
    expected = k_b * free * (inv_rm - 1.0 / rad)
    np.testing.assert_allclose(dv, expected, rtol=1e-10, atol=1e-14 * np.abs(expected).max())
    assert abs(dv.sum()) < 1e-13 * np.abs(dv).max()
    # bubbles smaller than R_m lose gas, larger ones gain
    assert np.all((dv < 0) == (1.0 / rad > inv_rm))


def test_two_isolated_bubbles_follow_the_ode_then_the_small_one_vanishes():
    """No contacts: a_i = 2 pi R_i in 2D, so dR_i/dt = K_b (1/R_m - 1/R_i) with
    1/R_m = 2 / (R_1 + R_2); R_1^2 + R_2^2 stays constant."""
    r1, r2 = 0.05, 0.08
    eps, ratio = 0.05, 0.5
    r_in = 0.5 * (r1 + r2)
    k_b = ratio * eps * r_in**2
    sc = explicit_scene([1.0, 1.0], [[0.25, 0.25], [0.75, 0.75]], [r1, r2],
                        [{"effects": ["gas_bulk"], "until": {"t_star": 20}}],
                        physics={"epsilon": eps, "r_min": 0.1, "gas_bulk_ratio": ratio},
                        integrator={"method": "pc2", "tol": 1e-9},
                        output={"series_dt_star": 0.02, "snapshots": 2})
    res = foamlab.run(sc)

    def rhs(t, r):
        inv_rm = 2.0 / (r[0] + r[1])
        return [k_b * (inv_rm - 1.0 / r[0]), k_b * (inv_rm - 1.0 / r[1])]

    total = math.pi * (r1**2 + r2**2)
    two = res.series["N"] == 2
    t = res.series["t"][two]
    assert two.sum() > 20
    sol = solve_ivp(rhs, (0.0, t[-1]), [r1, r2], t_eval=t, rtol=1e-11, atol=1e-14)
    # mean_R of the two bubbles against the ODE, until the small one is nearly gone
    keep = sol.y[0] > 0.3 * r1
    np.testing.assert_allclose(res.series["mean_R"][two][keep],
                               0.5 * (sol.y[0] + sol.y[1])[keep], rtol=1e-6)
    assert np.abs(res.series["total_gas"] - total).max() <= 1e-13 * total
    assert res.summary["removed"] == 1 and res.summary["n_final"] == 1
    assert res.snapshots[-1]["radii"][0] == pytest.approx(math.sqrt(total / math.pi), rel=1e-12)


def test_with_films_in_a_foam_the_gas_is_conserved_through_removals():
    sc = {"n": 150, "phi": 0.9, "seed": 4,
          "physics": {"epsilon": 0.05, "gas_bulk_ratio": 0.5},
          "stages": [{"effects": ["elastic", "gas_film", "gas_bulk"],
                      "until": {"n_below": 110, "t_star": 40}}],
          "output": {"series_dt_star": 0.5, "snapshots": 2}}
    res = foamlab.run(sc)
    assert res.summary["removed"] >= 40
    total = res.series["total_gas"]
    assert np.abs(total - total[0]).max() <= 1e-12 * total[0]
    # coarsening: the mean radius grows
    assert res.series["mean_R"][-1] > 1.1 * res.series["mean_R"][0]
    v = volume_of(res.snapshots[-1]["radii"], 2)
    assert v.sum() == pytest.approx(total[0], rel=1e-12)
