"""A tiny real jamming sweep (2D, N = 100, through ``foamlab sweep``): p ≈ 0 below jamming, p
increasing with φ above, z near or above 2D there, G0 > 0 well above; the measured minimum is
a converged, stable minimum; G0 there equals a G* probe's of the same state; the study
writes its summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from foamlab.analysis import jamming as ja
from foamlab.studies.jamming import jamming_study, point_scene
from foamlab.studies.jamming.study import _measure_all, _sweep

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("jam")
    _sweep(root, point_scene(2, 100), {"phi": [0.78, 0.86, 0.90, 0.95]}, workers=2,
           scheduler=None)
    _measure_all(root / "sweep", 2)
    return sorted(ja.load_points(root / "sweep"), key=lambda p: p["phi"])


def test_pressure_is_zero_below_and_grows_above_jamming(sweep):
    low, *high = sweep
    assert low["phi"] == 0.78 and not low["jammed"]
    assert low["p_hat"] < 1e-8 and low["z"] == 0.0 and low["rattler_fraction"] == 1.0
    assert all(p["jammed"] for p in high)
    pressures = [p["pressure"] for p in high]
    assert np.all(np.diff(pressures) > 0), pressures
    assert pressures[-1] > 5 * pressures[0]
    for p in high:
        assert p["z"] >= 3.9, p  # z_c = 4 (the isostatic count of N ~ 100 is a bit below)
    assert high[-1]["z"] > high[0]["z"] > 4.0


def test_measured_minimum_is_a_converged_minimum_and_g0_is_positive_above(sweep):
    for p in sweep:
        assert p["relaxed"] and p["converged"] and p["gstar_converged"], p
        assert p["max_force"] < 1e-10
    assert sweep[0]["gstar_unjammed"] and sweep[0]["g0"] == 0.0
    for p in sweep[2:]:
        assert p["g0"] > 0 and p["gstar_shear_stable"]


def test_quick_study_writes_a_json_summary(tmp_path):
    s = jamming_study(tmp_path, quick=True, dims=(2,), seeds=[1], workers=2, n=100)
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "points_2d.csv").is_file()
    assert json.loads((tmp_path / "summary.json").read_text()) == s
    d = s["dims"]["2"]
    assert d["n"] == [100] and d["seeds"] == [1] and d["n_points"] >= 8
    pj = d["phi_j"]["pressure"]["value"]
    assert pj is not None and 0.78 < pj < 0.90
    assert set(d["exponents"]) >= {"pressure", "z_excess", "g0"}
    assert len(s["commands"]["2"]) == 2 and "sweep" in s["commands"]["2"][0]


def test_bad_arguments_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="dims"):
        jamming_study(tmp_path, dims=(4,))
    with pytest.raises(ValueError, match="seeds"):
        jamming_study(tmp_path, seeds=[])


def test_g0_is_what_a_gstar_probe_of_the_same_placement_gives(tmp_path):
    """A run with a relaxed G* probe at t* = 0 and no stage linearises about the same minimum
    (the same relaxation, deterministic): the same G0 and trust fields, bit for bit."""
    import foamlab
    from foamlab.studies.jamming import measure_state

    scene = point_scene(2, 100, phi=0.86, seed=4)
    scene["probes"] = {"gstar": {"at_t_star": [0], "omega": {"min": 1e-4, "max": 1.0,
                                                              "points": 2}}}
    res = foamlab.run(scene)
    rec = res.gstar[0]
    snap = res.snapshots[-1]
    m = measure_state(snap["positions"], snap["radii"], snap["box"], res.summary["r_in"])
    assert rec["converged"] and m["converged"]
    for k in ("g0", "g_aff", "n_rattlers", "max_force", "fire_steps", "unjammed",
              "shear_stable"):
        assert m[k] == rec[k], k
    assert m["z"] > 4.0 and m["p_hat"] > 1e-4
