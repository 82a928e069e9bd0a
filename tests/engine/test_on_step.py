"""The per-step hook ``Simulation.frames(on_step=...)``: sees every accepted step, reads the
same rows as the series, stops a run like a cancel, and leaves the trajectory unchanged."""

import numpy as np

from foamlab.engine.simulation import Simulation
from foamlab.scene import load_scene


def scene():
    return load_scene({
        "n": 120, "phi": 0.9, "seed": 5, "physics": {"epsilon": 0.02},
        "integrator": {"method": "pc2", "tol": 1e-5},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.5, "rate": 2}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": 100, "t_star": 20}},
        ],
        "output": {"series_dt_star": 0.5, "snapshots": 3},
    })


def run(on_step=None):
    sim = Simulation(scene())
    frames = list(sim.frames(on_step=on_step))
    return sim, frames


def test_on_step_sees_every_accepted_step_and_reads_the_series_rows():
    steps, rows_seen = [], {}

    def hook(step):
        steps.append(step)
        rows_seen[len(steps)] = step.observe()  # keyed by the accepted-step count

    sim, frames = run(hook)
    done = frames[-1].data
    assert done["stop_reason"] == "completed"
    assert len(steps) == done["integrator"]["accepted"] > 50
    gas = [s for s in steps if s.stage == 1]
    assert gas and all(b.t_star > a.t_star for a, b in zip(gas, gas[1:], strict=False))
    assert all(b.n <= a.n for a, b in zip(gas, gas[1:], strict=False))
    assert all(s.n <= s.n_before for s in steps)
    assert any(s.n < s.n_before for s in gas), "the run removed bubbles"
    assert all(b.n_before == a.n for a, b in zip(steps, steps[1:], strict=False))
    # every series row after the first (the t = 0 state) is one of the observed steps
    series = [f.data["row"] for f in frames if f.kind == "series"][1:]
    by_time = {r["t"]: r for r in rows_seen.values()}
    assert len(series) > 5
    for row in series:
        assert by_time[row["t"]] == row


def test_on_step_leaves_the_trajectory_unchanged():
    _, plain = run()
    _, hooked = run(lambda step: step.observe() and None)
    rows_a = [f.data["row"] for f in plain if f.kind == "series"]
    rows_b = [f.data["row"] for f in hooked if f.kind == "series"]
    assert rows_a == rows_b
    snap_a = [f.data["positions"] for f in plain if f.kind == "snapshot"]
    snap_b = [f.data["positions"] for f in hooked if f.kind == "snapshot"]
    assert all(np.array_equal(a, b) for a, b in zip(snap_a, snap_b, strict=True))


def test_a_truthy_return_stops_the_run_cleanly():
    seen = []

    def hook(step):
        seen.append(step)
        return step.stage == 1 and step.n < step.n_before  # stop at the first removal

    sim, frames = run(hook)
    done = frames[-1]
    assert done.kind == "done"
    assert done.data["stop_reason"] == "cancelled" and done.data["ok"]
    assert done.data["integrator"]["accepted"] == len(seen)
    assert sim.state.n == seen[-1].n < seen[-1].n_before
    # the stopped stage is reported and its last state written as a row
    assert done.data["stages"][-1]["stop"] == "cancelled"
    last_row = [f.data["row"] for f in frames if f.kind == "series"][-1]
    assert last_row["t"] == seen[-1].t and last_row["N"] == seen[-1].n
