"""G* probes inside runs: taken at the requested ages, without changing the trajectory."""

import json

import numpy as np

import foamlab
from foamlab.cli import main


def coarsening(probes=None):
    sc = {"n": 150, "phi": 0.9, "seed": 9, "physics": {"epsilon": 0.02},
          "integrator": {"method": "pc2", "tol": 1e-5},
          "stages": [
              {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.5, "rate": 2}},
              {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-5, "window": 50}}},
              {"effects": ["elastic", "gas_film"], "until": {"t_star": 4}},
          ],
          "output": {"series_dt_star": 0.25, "snapshots": 3}}
    if probes:
        sc["probes"] = {"gstar": probes}
    return sc


def test_probes_appear_at_the_requested_ages_and_leave_the_run_unchanged():
    plain = foamlab.run(coarsening())
    probed = foamlab.run(coarsening({"at_t_star": [0, 1, 2.5], "damping": "contact",
                                     "omega": {"min": 1e-4, "max": 1, "points": 12}}))
    for col in plain.series:
        assert np.array_equal(plain.series[col], probed.series[col]), col
    ages = [g["t_star"] for g in probed.gstar]
    assert [g["t_star_target"] for g in probed.gstar] == [0, 1, 2.5]
    for target, age in zip([0, 1, 2.5], ages, strict=True):
        assert target <= age < target + 0.05  # the first state at or after the age
    for g in probed.gstar:
        assert len(g["omega"]) == 12 and np.all(np.isfinite(g["g_prime"]))
        assert np.allclose(np.array(g["omega_t_star"]), np.array(g["omega"]) / 0.02)
        assert g["damping"] == "contact" and g["g_aff"] > 0


def test_scene_without_stages_measures_the_given_state(tmp_path):
    rng = np.random.default_rng(0)
    n = 60
    box = [0.3, 0.3]
    rad = rng.normal(0.02, 0.004, n)
    pos = rng.uniform(0, 0.3, (n, 2))
    sc = {"initial": {"box": box, "positions": pos.tolist(), "radii": rad.tolist()},
          "probes": {"gstar": {"at_t_star": [0], "damping": "mean_field",
                               "omega": {"min": 1e-3, "max": 10, "points": 8}}},
          "output": {"snapshots": 1}}
    f = tmp_path / "s.json"
    f.write_text(json.dumps(sc))
    assert main(["run", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    spectra = json.loads((tmp_path / "o" / "gstar.json").read_text())
    assert len(spectra) == 1
    s = spectra[0]
    for key in ("t", "t_star", "omega", "omega_t_star", "g_prime", "g_double_prime", "g0",
                "g_aff", "tau_r", "n_rattlers", "damping"):
        assert key in s
    assert s["t"] == 0 and s["damping"] == "mean_field"
    # mean-field damping: G' approaches G_aff at high frequency
    assert abs(s["g_prime"][-1] - s["g_aff"]) < abs(s["g_prime"][0] - s["g_aff"])
    assert all(np.isfinite(s["g_prime"])) and all(np.isfinite(s["g_double_prime"]))
