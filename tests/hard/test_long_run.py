"""A long run: 10^6 euler steps of a small coarsening foam, with drift checks."""

import numpy as np

from foamlab.engine.geometry import minimum_image_array
from foamlab.engine.prepare import initial_state
from foamlab.scene import load_scene

from .cases import generated, run_checked


def test_million_steps_conserve_gas_and_do_not_drift():
    """20 bubbles jammed (phi = 0.9) in a box two cells wide, elastic + gas_film, euler
    dt = 0.05, 10^6 steps (t = 5e4, t* = 0.5): total gas conserved to 1e-10 relative at every
    row, the centroid does not move beyond round-off while no bubble is removed (forces are
    pairwise antisymmetric), nothing goes non-finite or negative."""
    sc = generated(2, 20, 0.9, [{"effects": ["elastic", "gas_film"],
                                 "until": {"steps": 1_000_000}}],
                   epsilon=1e-5, seed=8, integrator={"method": "euler", "dt": 0.05},
                   output={"series_dt_star": 0.01, "snapshots": 0})
    sc["stages"][0]["until"]["steps"] = 1_000_000
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    s = out.summary
    assert s["stop_reason"] == "completed", s["message"]
    assert s["integrator"]["accepted"] == 1_000_000
    gas = out.series("total_gas")
    assert np.abs(gas / gas[0] - 1).max() < 1e-10
    assert out.rows[-1]["t"] > 4.9e4
    x0 = initial_state(load_scene(sc)).x
    if out.state.n == 20:
        disp = minimum_image_array(out.state.x - x0[out.state.ids], out.state.box)
        assert np.abs(disp.sum(axis=0)).max() < 1e-12
    e = out.series("energy")
    assert np.all(np.isfinite(e)) and e.min() >= 0
