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
