"""--epsilons in the accuracy study: the runs at each epsilon are compared with the quasistatic
run (the epsilon -> 0 limit), which gets a row of its own (method "quasistatic")."""

import csv
import math

import pytest

from foamlab.cli import main
from foamlab.studies.accuracy import StudyParams, StudyParamsError, accuracy_study
from tests.scenes import tiny_coarsening


def scene():
    sc = tiny_coarsening("tiny quasistatic study", n=30)
    sc["stages"][2]["until"] = {"t_star": 0.5}
    return sc


@pytest.fixture(scope="module")
def rows():
    return accuracy_study(scene(), tols=[1e-4], dts=[], ref_tol=1e-7,
                          epsilons=[0.1, 0.01], eps_tol=1e-5)


def test_quasistatic_row_is_the_epsilon_reference(rows):
    qs = [r for r in rows if r["method"] == "quasistatic"]
    assert len(qs) == 1 and qs[0]["role"] == "epsilon_reference" and qs[0]["ok"]
    assert qs[0]["epsilon"] is None and qs[0]["tol"] == 1e-5
    assert qs[0]["err_mean_R"] == 0.0 and qs[0]["err_z"] == 0.0
    eps = sorted((r for r in rows if r["role"] == "epsilon"), key=lambda r: -r["epsilon"])
    assert [r["epsilon"] for r in eps] == [0.1, 0.01]
    for r in eps:
        assert r["ok"] and r["method"] == "pc2"
        assert math.isfinite(r["err_mean_R"]) and r["err_mean_R"] > 0.0
    # the smaller epsilon is closer to the limit in <R>, and its note gives the order
    assert eps[1]["err_mean_R"] < eps[0]["err_mean_R"]
    assert "order in epsilon (err_mean_R)" in eps[1]["note"]


def test_smallest_reference_keeps_the_old_comparison():
    p = StudyParams.parse({"epsilons": [0.1, 0.01], "epsilon_reference": "smallest"})
    assert p.epsilon_reference == "smallest"
    with pytest.raises(StudyParamsError) as exc:
        StudyParams.parse({"epsilons": [0.1, 0.01], "epsilon_reference": "limit"})
    assert exc.value.errors[0][0] == "epsilon_reference"


def test_cli_writes_and_prints_the_quasistatic_row(tmp_path, capsys):
    """Printed too: the table's line for the quasistatic row (no epsilon) once crashed the
    command after the files were written (exit 1, as if the study had failed)."""
    import json

    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene()))
    out = tmp_path / "out"
    rc = main(["accuracy", str(path), "--out", str(out), "--tols", "1e-4", "--dts", "",
               "--ref-tol", "1e-7", "--epsilons", "0.1,0.02"])
    assert rc in (0, None)
    printed = capsys.readouterr().out.splitlines()
    assert any(line.startswith("quasistatic ") and "eps=-" in line for line in printed), printed
    assert sum(line.startswith("pc2 ") for line in printed) >= 3, printed
    with open(out / "accuracy.csv") as fh:
        table = list(csv.DictReader(fh))
    methods = [r["method"] for r in table]
    assert "quasistatic" in methods
