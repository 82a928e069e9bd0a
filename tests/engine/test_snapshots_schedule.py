"""When snapshots are taken: the first and last state, the others spread over the gas stages
in t* (not over the run's progress, where most would fall on the preparation at t* = 0)."""

import numpy as np
import pytest

import foamlab
from foamlab.engine.simulation import Simulation
from foamlab.scene.schema import load_scene


def coarsening(n=100, until=None, snapshots=9, dim=2, phi=0.9):
    return {"name": "snap schedule", "seed": 3, "dim": dim, "n": n, "phi": phi,
            "physics": {"epsilon": 0.02},
            "integrator": {"method": "pc2", "tol": 1e-5},
            "stages": [
                {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 2.0}},
                {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-5, "window": 100}}},
                {"effects": ["elastic", "gas_film"], "until": until},
            ],
            "output": {"series_dt_star": 0.2, "snapshots": snapshots}}


def snapshot_t_stars(res):
    return np.array([s["t_star"] for s in res.snapshots])


def test_snapshots_fall_evenly_in_t_star_when_the_gas_stage_ends_at_a_known_t_star():
    res = foamlab.run(coarsening(until={"t_star": 4.0}, snapshots=9))
    ts = snapshot_t_stars(res)
    end = res.summary["t_star_end"]
    assert len(ts) == 9
    assert res.snapshots[0]["t"] == 0.0 and ts[0] == 0.0  # the first state
    assert ts[-1] == end == res.series["t_star"][-1]       # the last state
    # each intermediate one is the first state at or after k/8 of the gas stage's t* span
    nominal = np.arange(1, 8) / 8 * end
    steps = np.diff(res.series["t_star"]).max()  # a row every 0.2 bounds a step from above
    assert np.all(ts[1:-1] >= nominal)
    assert np.all(ts[1:-1] - nominal <= steps)
    assert np.all(np.diff(ts) > 0)


def test_snapshots_spread_over_a_gas_stage_that_ends_by_n():
    """The stage ends when N < n_below, at a t* not known in advance: the snapshots still
    cover [0, t*_end] (the old rule put most of them at t* = 0, before coarsening). Until the
    first bubbles vanish N does not move, so the first gap spans that induction time; after
    it the spacing is even to within a factor of a few."""
    res = foamlab.run(coarsening(n=120, until={"n_below": 70, "t_star": 500}, snapshots=12))
    assert res.summary["stages"][-1]["stop"] == "n_below"
    ts = snapshot_t_stars(res)
    end = res.summary["t_star_end"]
    assert len(ts) == 12
    assert ts[0] == 0.0 and res.snapshots[0]["t"] == 0.0 and ts[-1] == end
    assert np.all(ts[1:] > 0)  # only the first state is before coarsening
    assert np.all(np.diff(ts) > 0)
    gaps = np.diff(ts)
    even = end / (len(ts) - 1)
    first_removal = res.series["t_star"][np.argmax(res.series["N"] < 120)]
    assert ts[1] <= first_removal + 0.5 * end, (ts, first_removal)
    assert gaps[1:].max() < 2.5 * even, (ts, even)
    assert 0.3 * end < ts.mean() < 0.7 * end


def test_a_scene_without_gas_exchange_keeps_the_progress_rule():
    from foamlab.engine.schedule import snapshot_progress

    sc = coarsening(n=40)
    sc["stages"] = sc["stages"][:2]
    sim = Simulation(load_scene(sc))
    seen = []
    for _fr in sim.frames(on_step=lambda info: seen.append(
            (snapshot_progress(sim), sim.overall_progress())) and False):
        pass
    assert seen and all(a == b for a, b in seen)


def test_the_schedule_does_not_change_the_trajectory():
    """Snapshots never shorten a step: the series is the same with 2 or 12 snapshots."""
    a = foamlab.run(coarsening(n=60, until={"n_below": 45}, snapshots=2))
    b = foamlab.run(coarsening(n=60, until={"n_below": 45}, snapshots=12))
    for key in a.series:
        np.testing.assert_array_equal(a.series[key], b.series[key])
    assert len(b.snapshots) == 12


def test_gas_stage_fraction_is_linear_in_t_star_for_self_similar_coarsening():
    """N^(-2/D) grows linearly in t* when <R>^2 does: halfway in N^(-2/D) is halfway in t*;
    with a known end time, the t* fraction counts too (the further one wins)."""
    import math

    from foamlab.engine.schedule import gas_stage_fraction
    from foamlab.engine.stages import StageClock

    class Until:
        n_below, t_star = 125, None

    clock = StageClock(t0=10.0, n0=1000, t_end=math.inf, t_end_reason=None)
    ts = lambda t=None: 0.0  # noqa: E731 - no time passes: only N counts
    assert gas_stage_fraction(clock, Until, 1000, ts, 3) == 0.0
    assert gas_stage_fraction(clock, Until, 125, ts, 3) == 1.0
    half = 0.025 ** -1.5  # N^(-2/3) halfway between 1000^(-2/3) = 0.01 and 125^(-2/3) = 0.04
    assert gas_stage_fraction(clock, Until, round(half), ts, 3) == pytest.approx(0.5, abs=2e-3)
    assert gas_stage_fraction(clock, Until, 571, ts, 2) == pytest.approx(
        (1 / 571 - 1e-3) / (8e-3 - 1e-3))
    timed = StageClock(t0=10.0, n0=1000, t_end=30.0, t_end_reason="t_star")
    at = lambda t=None: 0.1 * ((15.0 if t is None else t) - 10.0)  # noqa: E731 - a quarter on
    assert gas_stage_fraction(timed, Until, 1000, at, 3) == pytest.approx(0.25)
    assert gas_stage_fraction(timed, None, 1000, at, 3) == pytest.approx(0.25)
    assert gas_stage_fraction(clock, None, 1000, ts, 3) is None  # neither: the stage's progress
