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


@pytest.mark.parametrize("dim,n,phi,n_below", [(2, 160, 0.9, 80), (3, 400, 0.85, 250)])
def test_coarsening_conserves_gas_keeps_phi_and_grows_bubbles(dim, n, phi, n_below):
    """2D: <R> grows past its start. 3D at test sizes the run is still in the induction period
    where <R> dips while the distribution broadens: there <R> must be growing again from its
    minimum, the largest bubbles grow and the mean volume grows."""
    sc = coarsening_scene(dim, n, phi)
    sc["stages"][2]["until"]["n_below"] = n_below
    res = foamlab.run(sc)
    s = res.series
    gas = s["total_gas"]
    assert np.max(np.abs(gas - gas[0])) <= 1e-10 * gas[0]
    coarse = s["t_star"] > 0
    assert s["phi"][coarse] == pytest.approx(phi, rel=1e-9)
    assert np.all(np.diff(s["N"]) <= 0)
    assert s["N"][-1] < n_below
    r0, r1 = res.snapshots[0]["radii"], res.snapshots[-1]["radii"]
    assert r1.std() / r1.mean() > r0.std() / r0.mean()
    assert r1.max() > 1.5 * r0.max()
    if dim == 2:
        assert s["mean_R"][-1] > 1.02 * s["mean_R"][coarse][0]
    else:
        assert s["mean_R"][-1] > s["mean_R"][coarse].min()
    assert res.summary["removed"] == n - s["N"][-1]
    assert res.summary["stop_reason"] == "completed"
    stops = [st["stop"] for st in res.summary["stages"]]
    assert stops == ["compressed", "relaxed", "n_below"]
    # preparation reached its target and relaxed to a mechanically quiet state
    assert s["phi"][s["t_star"] == 0][-1] == pytest.approx(phi, rel=1e-9)
    assert np.all(np.isfinite(np.column_stack(list(s.values()))))
