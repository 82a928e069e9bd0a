"""One set of study parameters (StudyParams) for the function, the CLI and the HTTP route:
each rule, the reference-tolerance rule included, is enforced at all three, naming the field."""

import pytest

from foamlab.cli import main
from foamlab.studies.accuracy import (
    DEFAULT_TOLS,
    StudyParams,
    StudyParamsError,
    accuracy_study,
)
from tests.scenes import tiny_coarsening

TINY = tiny_coarsening("params scene", n=40)

BAD = [
    ({"tols": []}, "tols"),
    ({"tols": [1e-3, 1.0]}, "tols[1]"),
    ({"tols": [1e-3, 1e-3]}, "tols"),
    ({"dts": [0.1, 0.0]}, "dts[1]"),
    ({"dts": [2000.0]}, "dts[0]"),
    ({"ref_tol": 1e-3}, "ref_tol"),          # not tighter than min(DEFAULT_TOLS)
    ({"ref_tol": float("nan")}, "ref_tol"),
    ({"epsilons": [0.01]}, "epsilons"),
    ({"epsilons": [0.01, 2.0]}, "epsilons[1]"),
    ({"prepare": "twice"}, "prepare"),
    ({"tolerances": [1e-3]}, "tolerances"),
]


@pytest.mark.parametrize("data,field", BAD)
def test_bad_parameters_name_the_field(data, field):
    with pytest.raises(StudyParamsError) as exc:
        StudyParams.parse(data)
    assert field in [f for f, _ in exc.value.errors], exc.value.errors


def test_reference_must_be_tighter_than_every_tolerance():
    ok = StudyParams.parse({"tols": [1e-3, 1e-4], "ref_tol": 1e-5})
    assert ok.ref_tol < min(ok.tols)
    for ref in (1e-4, 5e-4):
        with pytest.raises(StudyParamsError) as exc:
            StudyParams.parse({"tols": [1e-3, 1e-4], "ref_tol": ref})
        assert [f for f, _ in exc.value.errors] == ["ref_tol"]
    # an invalid ladder is reported once, not as a second error of ref_tol
    with pytest.raises(StudyParamsError) as exc:
        StudyParams.parse({"tols": [1e-3, -1.0], "ref_tol": 1e-2})
    assert [f for f, _ in exc.value.errors] == ["tols[1]"]


def test_defaults_are_valid_and_strict_mode_refuses_strings_and_booleans():
    p = StudyParams()
    assert p.tols == list(DEFAULT_TOLS) and p.ref_tol < min(p.tols) and p.prepare == "shared"
    with pytest.raises(StudyParamsError):
        StudyParams.parse({"ref_tol": True}, strict=True)
    with pytest.raises(StudyParamsError):
        StudyParams.parse({"tols": ["1e-3"]}, strict=True)
    assert StudyParams.parse({"tols": ["1e-3"]}).tols == [1e-3]  # lax (Python callers)


def test_function_rejects_a_loose_reference_before_running(monkeypatch):
    """The rule was missing from the function: now it raises before any run starts."""
    import foamlab.studies.accuracy.study as study

    monkeypatch.setattr(study, "_run", lambda *a, **k: pytest.fail("a run started"))
    with pytest.raises(StudyParamsError) as exc:
        accuracy_study(TINY, tols=[1e-3, 1e-4], dts=[], ref_tol=1e-4)
    assert "ref_tol" in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_cli_reports_the_rule_with_the_option_name(tmp_path, capsys):
    scene = tmp_path / "s.json"
    scene.write_text('{"n": 10}')
    code = main(["accuracy", str(scene), "--out", str(tmp_path / "o"), "--tols", "1e-3,1e-4",
                 "--ref-tol", "1e-4"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--ref-tol" in err and "tighter" in err
    code = main(["accuracy", str(scene), "--out", str(tmp_path / "o"), "--dts", "0.1,0"])
    assert code == 2 and "--dts: value 2" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_route_uses_the_same_rules():
    """POST /api/accuracy validates through StudyParams (strictly) and the scene at once."""
    from foamlab.service.api.routes.accuracy import parse_study
    from foamlab.service.api.routes.jobs import BadBody

    scene, params = parse_study({"scene": TINY, "tols": [1e-3, 1e-4], "dts": [0.1],
                                 "ref_tol": 1e-6}, max_n=10_000)
    assert scene.n == 40 and StudyParams.parse(params) == StudyParams.parse(
        {"tols": [1e-3, 1e-4], "dts": [0.1], "ref_tol": 1e-6})
    with pytest.raises(BadBody) as exc:
        parse_study({"scene": {**TINY, "phi": 1.5}, "tols": [1e-3, 1e-4], "ref_tol": 1e-3},
                    max_n=10_000)
    fields = [d["field"] for d in exc.value.detail]
    assert exc.value.status == 422 and "ref_tol" in fields and "scene.phi" in fields


def test_cli_refuses_a_non_empty_out_and_force_replaces_only_the_study_files(tmp_path, capsys):
    """A study into a folder that holds other files is refused (exit 2, nothing run); with
    --force the study's own files are replaced and the user's are kept."""
    import json

    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(TINY))
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "accuracy.html").write_text("an old page 7f3a9c")
    args = ["accuracy", str(scene), "--out", str(out), "--tols", "1e-3", "--dts", "",
            "--ref-tol", "1e-5", "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err
    assert (out / "accuracy.html").read_text() == "an old page 7f3a9c"
    assert main(args + ["--force"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert "an old page 7f3a9c" not in (out / "accuracy.html").read_text()
    assert (out / "accuracy.csv").is_file()
