"""Many-bubble coarsening: conservation laws and the direction of the process, 2D and 3D."""

import numpy as np
import pytest

import foamlab


def coarsening_scene(dim, n, phi, **kw):
    sc = {"name": f"coarsen {dim}D", "seed": 7, "dim": dim, "n": n, "phi": phi,
          "physics": {"epsilon": 0.02},
          "integrator": {"method": "pc2", "tol": 1e-5},
          "stages": [
              {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 2.0}},
              {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-5, "window": 100}}},
              {"effects": ["elastic", "gas_film"], "until": {"n_below": n // 2, "t_star": 200}},
          ],
          "output": {"series_dt_star": 0.2, "snapshots": 3}}
    sc.update(kw)
    return sc


@pytest.mark.parametrize("dim,n,phi,t_star", [(2, 160, 0.9, 200), (3, 400, 0.72, 30)])
def test_coarsening_conserves_gas_keeps_phi_and_grows_bubbles(dim, n, phi, t_star):
    sc = coarsening_scene(dim, n, phi)
    sc["stages"][2]["until"]["t_star"] = t_star
    res = foamlab.run(sc)
    s = res.series
    gas = s["total_gas"]
    assert np.max(np.abs(gas - gas[0])) <= 1e-10 * gas[0]
    coarse = s["t_star"] > 0
    assert s["phi"][coarse] == pytest.approx(phi, rel=1e-9)
    assert np.all(np.diff(s["N"]) <= 0)
    assert s["N"][-1] < 0.97 * n
    # <R> first dips (the distribution broadens at fixed gas), then grows past its start
    assert s["mean_R"][-1] > 1.02 * s["mean_R"][coarse][0]
    r0, r1 = res.snapshots[0]["radii"], res.snapshots[-1]["radii"]
    assert r1.std() / r1.mean() > r0.std() / r0.mean()
    assert res.summary["removed"] == n - s["N"][-1]
    assert res.summary["stop_reason"] == "completed"
    stops = [st["stop"] for st in res.summary["stages"]]
    assert stops[:2] == ["compressed", "relaxed"] and stops[2] in ("n_below", "t_star")
    # preparation reached its target and relaxed to a mechanically quiet state
    assert s["phi"][s["t_star"] == 0][-1] == pytest.approx(phi, rel=1e-9)
    assert np.all(np.isfinite(np.column_stack(list(s.values()))))
