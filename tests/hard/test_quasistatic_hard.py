"""Hard cases for the quasistatic integrator (docs/engine.md "Quasistatic coarsening"): a bubble
vanishing beside a much larger one, and a foam near jamming where minima disappear as the
bubbles coarsen. Both must finish without reaching the step floor, every invariant of
:func:`cases.run_checked` holding after every step (gas to 1e-10, no NaN, positive volumes)."""

import math

import numpy as np
import pytest

from .cases import compress_relax, explicit, generated, run_checked

QS = {"method": "pc2", "tol": 1e-6, "quasistatic": {"tol": 1e-5, "ftol": 1e-9}}


def qs_coarsen(t_star):
    return {"effects": ["elastic", "gas_film"], "until": {"t_star": t_star},
            "integrator": {"method": "quasistatic"}}


def test_small_bubble_vanishes_beside_large_ones_quasistatically():
    """Big-small-big-small through the periodic box (radii 0.98 and 0.1: a 1:10 ratio), at
    equal spacing, so at equilibrium by symmetry: the small bubbles shrink beside the big ones
    (dR/dt diverging as they vanish), are landed on their removal volume, removed, and the
    gas ends in the big bubbles; the step size does not collapse on the way."""
    box = [4.0, 4.0]
    pos = [[0.5, 2.0], [1.5, 2.0], [2.5, 2.0], [3.5, 2.0]]
    radii = [0.98, 0.1, 0.98, 0.1]
    sc = explicit(box, pos, radii, [qs_coarsen(20.0)], epsilon=0.05, integrator=QS)
    sc["physics"]["r_min"] = 0.05
    out = run_checked(sc)
    assert out.sim.removed == 2 and out.state.n == 2
    assert np.allclose(out.state.rad, math.sqrt(0.98**2 + 0.1**2), rtol=1e-12)
    st = out.summary["stages"][0]
    assert st["steps_accepted"] < 500, st  # no collapse of the step as dR/dt diverges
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
