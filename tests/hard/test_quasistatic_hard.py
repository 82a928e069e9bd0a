"""Hard cases for the quasistatic integrator (docs/engine.md "Quasistatic coarsening"): a bubble
vanishing beside a much larger one, and a foam near jamming where minima disappear as the
bubbles coarsen. Both must finish without reaching the step floor, every invariant of
:func:`cases.run_checked` holding after every step (gas to 1e-10, no NaN, positive volumes)."""

import math

import numpy as np
import pytest

from .cases import R0, compress_relax, explicit, generated, run_checked

QS = {"method": "pc2", "tol": 1e-6, "quasistatic": {"tol": 1e-5, "ftol": 1e-9}}


def qs_coarsen(t_star):
    return {"effects": ["elastic", "gas_film"], "until": {"t_star": t_star},
            "integrator": {"method": "quasistatic"}}


@pytest.mark.slow
def test_neighbours_of_a_large_bubble_vanish_into_it_quasistatically():
    """A wet-to-dry packing (phi 0.95) with one bubble three times the others: bubbles next to
    it shrink and are removed (landed on the removal volume, then re-equilibrated); the
    large bubble grows, and every state is at equilibrium."""
    rng = np.random.default_rng(7)
    radii = rng.normal(R0, 0.3 * R0, 80).clip(0.4 * R0)
    radii[0] = 3 * R0
    side = (math.pi * (radii**2).sum() / 0.95) ** 0.5
    x = rng.uniform(0, side, (radii.size, 2))
    sc = explicit([side] * 2, x, radii,
                  [{"effects": ["elastic"], "until": {"t": 30}}, qs_coarsen(2.0)],
                  epsilon=0.05, integrator=QS)
    out = run_checked(sc, allow=("completed", "bubble_too_large"))
    assert out.sim.removed > 0
    big = np.flatnonzero(out.state.ids == 0)
    assert big.size == 1 and out.state.rad[big[0]] > radii[0]
    assert out.summary["integrator"]["quasistatic"]["max_force"] <= 1e-9


@pytest.mark.parametrize("phi", [0.85, 0.86])
def test_near_jamming_minima_disappear_and_the_run_goes_on(phi):
    """Just above 2D jamming (phi_J ~ 0.84) coarsening unjams and rejams the packing:
    rearrangements (steps whose equilibrium jumps, or needs an avalanche) are located and
    taken; the run reaches its t* without a step floor."""
    sc = generated(2, 50, phi, compress_relax(rate=2.0, window=100) + [qs_coarsen(1.0)],
                   cv=0.3, integrator=QS)
    out = run_checked(sc, allow=("completed", "bubble_too_large"))
    qs = out.summary["integrator"]["quasistatic"]
    assert qs["relaxations"] > 0
    assert out.summary["stop_reason"] != "step_floor"
