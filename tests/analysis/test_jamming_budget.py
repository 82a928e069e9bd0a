"""The FIRE step budget of a jamming point's relaxation (``max_steps``): a point whose
relaxation runs out of it is reported unconverged, with the steps it took, and left out of
the fits; a larger budget recovers it, with the same minimum as the default budget. The full
study's default sizes are the measured ones (2D N = 1000, 3D N = 500)."""

from __future__ import annotations

import json

import pytest

import foamlab
from foamlab.analysis import jamming as ja
from foamlab.studies.jamming import CONFIGS, jamming_study, measure_state, point_scene
from foamlab.studies.jamming.measure import MAX_STEPS, MEASURE_JSON
from foamlab.studies.jamming.study import _measure_all, _sweep


@pytest.fixture(scope="module")
def placement():
    res = foamlab.run(point_scene(2, 100, phi=0.86, seed=4))
    snap = res.snapshots[-1]
    return snap["positions"], snap["radii"], snap["box"], res.summary["r_in"]


def test_a_small_budget_leaves_the_point_unconverged_and_a_larger_one_recovers_it(placement):
    x, rad, box, f0 = placement
    full = measure_state(x, rad, box, f0)
    assert full["converged"] and full["max_steps"] == MAX_STEPS
    need = full["fire_steps"]
    assert need > 200, need  # the placement needs some relaxing (else the test says nothing)
    short = measure_state(x, rad, box, f0, max_steps=need // 4)
    assert short["converged"] is False and short["max_steps"] == need // 4
    assert short["fire_steps"] <= need // 4
    assert short["max_force"] > 1e-10 and "FIRE" in (short["reason"] or "")
    again = measure_state(x, rad, box, f0, max_steps=4 * need)
    assert again["converged"] and again["fire_steps"] == need
    for k in ("z", "pressure", "energy", "g0", "g_aff", "max_force"):
        assert again[k] == full[k], k  # the same minimum, bit for bit
    assert x.shape == (100, 2)  # measure_state relaxed a copy


def test_the_study_passes_the_budget_to_each_point_and_a_rerun_recovers_it(tmp_path):
    _sweep(tmp_path, point_scene(2, 100, seed=4), {"phi": [0.86]}, workers=1, scheduler=None)
    sweep = tmp_path / "sweep"
    _measure_all(sweep, 1, None, 1e-10, 50)
    (meas,) = sweep.glob(f"points/*/{MEASURE_JSON}")
    rec = json.loads(meas.read_text())
    assert rec["max_steps"] == 50 and rec["converged"] is False
    res = ja.analyse_jamming(ja.load_points(sweep), 2)
    assert res["n_unconverged"] == 1 and res["n_points"] == 0
    meas.unlink()  # measure again with the default budget
    _measure_all(sweep, 1)
    rec = json.loads(meas.read_text())
    assert rec["max_steps"] == MAX_STEPS and rec["converged"] is True
    assert ja.analyse_jamming(ja.load_points(sweep), 2)["n_unconverged"] == 0


def test_bad_budget_names_the_field(tmp_path, placement):
    for bad in (0, -5, 1.5, True, "100"):
        with pytest.raises(ValueError, match="max_steps"):
            jamming_study(tmp_path, dims=(2,), max_steps=bad)
        with pytest.raises(ValueError, match="max_steps"):
            measure_state(*placement, max_steps=bad)
    assert not (tmp_path / "2d").exists()  # refused before any sweep ran


def test_full_default_sizes_are_the_measured_ones():
    assert CONFIGS["full"]["n"] == {2: 1000, 3: 500}
    assert CONFIGS["quick"]["n"] == {2: 200, 3: 200}
