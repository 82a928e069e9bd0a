"""The work–precision study (foamlab.studies.accuracy): errors shrink with the tolerance, the
reference has zero error against itself, the CSV has its columns, the CLI rejects bad options."""

import csv

import numpy as np
import pytest

from foamlab.cli import main
from foamlab.studies.accuracy import COLUMNS, accuracy_study, write_csv
from tests.scenes import tiny_coarsening

TINY = tiny_coarsening("tiny accuracy scene", n=60)


@pytest.fixture(scope="module")
def study():
    return accuracy_study(TINY, tols=[1e-3, 1e-4, 1e-5], dts=[0.1, 50.0], ref_tol=1e-9)


def test_reference_has_zero_error_against_itself(study):
    ref = [r for r in study if r["role"] == "reference"]
    assert len(ref) == 1 and ref[0]["ok"] and ref[0]["tol"] == 1e-9
    for c in ("err_mean_R", "err_N", "err_z", "err_mean_R_same_N", "dt_star_removal"):
        assert ref[0][c] == 0.0
    assert ref[0]["grid_points"] > 10


def test_error_shrinks_with_the_tolerance(study):
    """Over the ladder 1e-3, 1e-4, 1e-5 the continuous errors fall (within a noise factor of
    1.5 per rung) and fall overall; the work (steps) grows."""
    rows = sorted((r for r in study if r["role"] == "tol"), key=lambda r: -r["tol"])
    assert [r["tol"] for r in rows] == [1e-3, 1e-4, 1e-5] and all(r["ok"] for r in rows)
    for c in ("dt_star_removal", "err_mean_R_same_N"):
        e = [r[c] for r in rows]
        assert all(np.isfinite(e))
        assert e[1] <= 1.5 * e[0] and e[2] <= 1.5 * e[1], (c, e)
        assert e[2] < e[0], (c, e)
    steps = [r["steps"] for r in rows]
    assert steps[0] < steps[1] < steps[2]


def test_unstable_euler_is_recorded_not_raised(study):
    """dt = 50 drives a vanishing bubble's volume negative: the row is kept with NaN errors
    and the engine's message; the stable dt has finite errors."""
    eul = {r["dt"]: r for r in study if r["method"] == "euler"}
    bad = eul[50.0]
    assert not bad["ok"] and bad["stop_reason"] == "unstable"
    assert all(np.isnan(bad[c]) for c in ("err_mean_R", "err_N", "err_z"))
    assert "euler" in bad["note"] and "dt" in bad["note"]
    assert eul[0.1]["ok"] and np.isfinite(eul[0.1]["err_mean_R"])


def test_csv_has_the_columns(study, tmp_path):
    p = tmp_path / "accuracy.csv"
    write_csv(study, p)
    with open(p) as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    for c in ("method", "tol", "dt", "wall_s", "steps", "rejected", "err_mean_R", "err_N",
              "err_z"):
        assert c in reader.fieldnames
    assert list(reader.fieldnames) == list(COLUMNS)
    assert len(rows) == len(study)


@pytest.mark.parametrize("opt,val", [("--tols", "1e-3,abc"), ("--tols", "-1e-3"),
                                     ("--tols", ""), ("--dts", "0.1,0"),
                                     ("--ref-tol", "1e-2")])
def test_cli_bad_option_exits_2_naming_it(tmp_path, capsys, opt, val):
    scene = tmp_path / "s.json"
    scene.write_text('{"n": 10}')
    code = main(["accuracy", str(scene), "--out", str(tmp_path / "o"), opt, val])
    assert code == 2
    assert opt in capsys.readouterr().err


def test_the_warm_up_runs_every_method_of_the_plan(monkeypatch):
    """Untimed, five steps a stage of pc2 and of each other method the study times (euler,
    the quasistatic run), so no method's first timed run carries its compilation."""
    from foamlab.scene import load_scene
    from foamlab.studies.accuracy import study
    from tests.scenes import tiny_coarsening

    seen = []
    monkeypatch.setattr(study, "_run", lambda sc, *a, **k: seen.append(sc) or {})
    base = load_scene(tiny_coarsening("warm", n=30))
    plan = study._plan(study.StudyParams.parse({"tols": [1e-4], "dts": [0.1],
                                                "epsilons": [0.1, 0.01]}), 1e-4)
    study._warm_up(base, plan)
    methods = [{st.integrator.method if st.integrator else sc.integrator.method
                for st in sc.stages} | {sc.integrator.method} for sc in seen]
    assert methods == [{"pc2"}, {"euler"}, {"pc2", "quasistatic"}], methods
    assert all(st.until.steps == 5 for sc in seen for st in sc.stages)
    assert seen[1].integrator.dt == 0.1
