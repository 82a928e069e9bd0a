"""Removal times converge at the integrator's order: a step lands on the time a bubble's
volume reaches the removal volume (the crossing of r_min <R_in> located within the step),
instead of the removal waiting for the end of the step that crossed it (an error of up to one
step, first order in h whatever the method).

The reference is the two-bubble exchange ODE of test_gas_film.py, with the small bubble's centre
inside the large one (d < max R: the contact area is the smaller bubble's chord/disk, a smooth
right-hand side, so the methods show their order)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import foamlab
from foamlab.engine.simulation import Simulation
from foamlab.scene import load_scene

from .helpers import explicit_scene

R1, R2, D, R_MIN = 0.04, 0.06, 0.05, 0.3
R_IN = 0.5 * (R1 + R2)


def _c(dim):
    return math.pi if dim == 2 else 4 * math.pi / 3


def ode_removal_time(dim):
    """t at which the small bubble's radius reaches r_min <R_in> (the film ODE, k = eps R_in^2,
    eps = 1; d < max R throughout: contact area 2 min R (2D), pi min R^2 (3D))."""
    c, k = _c(dim), R_IN**2

    def rad(v):
        return (max(v, 0.0) / c) ** (1 / dim)

    def rhs(t, v):
        a, b = rad(v[0]), rad(v[1])
        area = 2 * min(a, b) if dim == 2 else math.pi * min(a, b) ** 2
        f = k * area * (1 / b - 1 / a)
        return [f, -f]

    def vanish(t, v):
        return rad(v[0]) - R_MIN * R_IN

    vanish.terminal = True
    sol = solve_ivp(rhs, (0, 100), [c * R1**dim, c * R2**dim], events=vanish, rtol=1e-13,
                    atol=1e-18, method="DOP853")
    return float(sol.t_events[0][0])


def removal_time(dim, integrator):
    """The run's removal time (t after the step whose removal took N from 2 to 1)."""
    box = [1.0] * dim
    pos = [[0.5] * dim, [0.5 + D] + [0.5] * (dim - 1)]
    sc = explicit_scene(box, pos, [R1, R2],
                        [{"effects": ["gas_film"], "until": {"t_star": 20}}],
                        physics={"epsilon": 1.0, "r_min": R_MIN}, integrator=integrator,
                        output={"series_dt_star": 1.0, "snapshots": 0})
    sim = Simulation(load_scene(sc))
    seen = []
    for fr in sim.frames(on_step=lambda s: seen.append(s.t) if s.n < s.n_before else None):
        if fr.kind == "done":
            assert fr.data["ok"] and fr.data["removed"] == 1, fr.data
    assert len(seen) == 1
    return seen[0]


@pytest.mark.parametrize("dim", [2, 3])
def test_pc2_removal_time_is_second_order_in_the_step(dim):
    """pc2 at a fixed step (dt_initial = dt_max = h, a loose tol): the removal-time error falls
    4x per halving of h and stays below 0.3 h^2. Detected at step ends it was up to one step
    (2D: 2.1e-2 at h = 0.1, 0.05 and 0.025 alike)."""
    t_ode = ode_removal_time(dim)
    hs = [0.1, 0.05, 0.025]
    err = [abs(removal_time(dim, {"method": "pc2", "tol": 0.9, "dt_initial": h, "dt_max": h})
               - t_ode) for h in hs]
    for h, e in zip(hs, err, strict=True):
        assert e <= 0.3 * h**2, (hs, err)
    orders = [math.log2(err[k] / err[k + 1]) for k in range(len(hs) - 1)]
    assert min(orders) >= 1.7, (err, orders)


def test_pc2_removal_time_converges_with_the_tolerance():
    """Adaptive pc2: the removal-time error falls with tol (about tol^(2/3): second order in
    a step that scales as tol^(1/3)), at least 3x per decade."""
    t_ode = ode_removal_time(2)
    err = [abs(removal_time(2, {"method": "pc2", "tol": tol}) - t_ode)
           for tol in (1e-4, 1e-5, 1e-6)]
    assert err[0] / err[1] >= 3 and err[1] / err[2] >= 3, err
    assert err[2] < 1e-4, err


def test_euler_removal_time_has_the_trajectory_first_order_error():
    """Fixed-step euler: the removal-time error is C dt with one constant C (the trajectory's
    first-order error), not C dt plus a fraction of a step that depends on where the step
    ends fall: err/dt agrees within 5% over dt = 0.04 ... 0.005."""
    t_ode = ode_removal_time(2)
    dts = [0.04, 0.02, 0.01, 0.005]
    per_dt = [(removal_time(2, {"method": "euler", "dt": dt}) - t_ode) / dt for dt in dts]
    assert max(per_dt) <= 1.05 * min(per_dt) and min(per_dt) > 0, per_dt


def test_two_bubbles_crossing_in_one_step_beside_a_large_one_are_both_landed():
    """Two equal small bubbles on either side of a large one reach r_min in the same step: the
    step lands on their common crossing and both are removed there (gas conserved, no step
    floor, the run completes)."""
    dim = 2
    rs, rb, d = 0.02, 0.08, 0.07
    pos = [[0.5 - d, 0.5], [0.5, 0.5], [0.5 + d, 0.5]]
    sc = explicit_scene([1.0, 1.0], pos, [rs, rb, rs],
                        [{"effects": ["gas_film"], "until": {"t_star": 50}}],
                        physics={"epsilon": 1.0, "r_min": 0.3},
                        integrator={"method": "pc2", "tol": 1e-6},
                        output={"series_dt_star": 0.5, "snapshots": 2})
    sim = Simulation(load_scene(sc))
    events = []
    done = None
    for fr in sim.frames(on_step=lambda s: events.append((s.t, s.n_before, s.n))
                         if s.n < s.n_before else None):
        if fr.kind == "done":
            done = fr.data
    assert done["ok"] and done["stop_reason"] == "completed", done
    assert events and events[0][1:] == (3, 1), events
    v0 = _c(dim) * (2 * rs**dim + rb**dim)
    res = foamlab.run(sc)
    assert np.all(np.abs(res.series["total_gas"] - v0) <= 1e-13 * v0)
    assert res.snapshots[-1]["radii"][0] == pytest.approx((v0 / math.pi) ** 0.5, rel=1e-12)
