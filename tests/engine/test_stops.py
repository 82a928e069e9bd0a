"""Stop conditions and clear stops: t, t_star, n_below, relaxed, steps; bubble too large;
the step-size floor."""

import numpy as np
import pytest

import foamlab

from .helpers import explicit_scene


def base(stages, **kw):
    sc = {"n": 60, "phi": 0.9, "seed": 4, "physics": {"epsilon": 0.05}, "stages": stages,
          "output": {"snapshots": 2, "series_dt": 1.0}}
    sc.update(kw)
    return sc


def test_until_t_lands_exactly_on_the_time():
    res = foamlab.run(base([{"effects": ["elastic"], "until": {"t": 7.25}}]))
    assert res.series["t"][-1] == 7.25
    assert res.summary["stages"][0]["stop"] == "t"


def test_until_t_star_counts_coarsening_age_from_the_first_gas_stage():
    res = foamlab.run(base([{"effects": ["elastic"], "until": {"t": 10}},
                            {"effects": ["elastic", "gas_film"], "until": {"t_star": 1.5}}]))
    assert res.series["t_star"][-1] == pytest.approx(1.5, rel=1e-12)
    assert res.series["t"][-1] == pytest.approx(10 + 1.5 / 0.05, rel=1e-12)
    assert np.all(res.series["t_star"][res.series["t"] <= 10] == 0)


def test_until_steps_and_relaxed():
    res = foamlab.run(base([{"effects": ["elastic"], "until": {"steps": 37}}]))
    assert res.summary["integrator"]["accepted"] == 37
    res = foamlab.run(base([{"effects": ["elastic"],
                             "until": {"relaxed": {"rtol": 1e-4, "window": 20}}}]))
    assert res.summary["stages"][0]["stop"] == "relaxed"


def test_n_below_stops_as_soon_as_n_drops_below():
    res = foamlab.run(base([{"effects": ["elastic", "gas_film"], "until": {"n_below": 50}}],
                           physics={"epsilon": 0.2}))
    assert res.series["N"][-1] == 49 or res.series["N"][-1] < 50
    assert res.series["N"][-2] >= 50


def test_bubble_larger_than_half_the_box_stops_clearly():
    # two bubbles, one swallowing the other in a box barely larger than the final bubble
    sc = explicit_scene([0.2, 0.2], [[0.1, 0.1], [0.14, 0.1]], [0.046, 0.025],
                        [{"effects": ["gas_film"], "until": {"t_star": 100}}],
                        physics={"epsilon": 1.0})
    res = foamlab.run(sc)
    assert res.summary["stop_reason"] == "bubble_too_large"
    assert "half the box" in res.summary["message"]
    assert res.summary["ok"]


def test_step_size_floor_stops_with_a_clear_error():
    sc = base([{"effects": ["elastic"], "until": {"t": 10}}],
              integrator={"method": "pc2", "tol": 1e-14, "dt_min": 1e-3, "dt_initial": 1e-2})
    sc["phi"] = 0.95
    res = foamlab.run(sc)
    assert res.summary["ok"] is False
    assert res.summary["stop_reason"] == "step_floor"
    assert "dt_min" in res.summary["message"]


def test_streaming_run_can_be_cancelled_between_chunks():
    import time

    from foamlab.runner import stream

    t0 = time.perf_counter()
    kinds = []
    for f in stream(base([{"effects": ["elastic"], "until": {"t": 1e9}}], n=400),
                    should_stop=lambda: time.perf_counter() - t0 > 0.5, chunk_seconds=0.05):
        kinds.append(f.kind)
        if f.kind == "done":
            assert f.data["stop_reason"] == "cancelled"
    assert kinds[-1] == "done" and "progress" in kinds
    assert time.perf_counter() - t0 < 3.0
