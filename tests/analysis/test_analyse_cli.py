"""`foamlab analyse PATH [--json]`: the text summary and the JSON of a run folder and of a
sweep folder; exit 2 with a message for a folder that is neither."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from foamlab.analysis import analyse_folder
from foamlab.cli.main import main

DATA = Path(__file__).resolve().parents[1] / "data" / "analysis_run"


def test_text_and_json_of_a_run_folder(capsys):
    assert main(["analyse", str(DATA)]) == 0
    out = capsys.readouterr().out
    want = analyse_folder(DATA)["alpha"]
    assert f"α            {want['value']:.3g} ± {want['stderr']:.3g}" in out
    assert "never below z_c" in out and "1 shear-unstable" in out
    assert main(["analyse", str(DATA), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["alpha"]["value"] == pytest.approx(want["value"], rel=1e-12)
    assert got["alpha"]["window"] == pytest.approx(want["window"])


def test_sweep_folder(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text(json.dumps({"grid": {"seed": [3, 4]}}))
    for i in range(2):
        shutil.copytree(DATA, tmp_path / "points" / f"{i:03d}-seed={i}")
    assert main(["analyse", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 runs in 1 groups by phi" in out
    assert main(["analyse", str(tmp_path), "--json", "--by", "n"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["kind"] == "sweep" and got["by"] == "n" and got["groups"][0]["key"] == 800


def test_folder_of_runs_analyses_the_finished_ones(tmp_path, capsys):
    for i in range(2):
        shutil.copytree(DATA, tmp_path / f"run{i}")
    shutil.copytree(DATA, tmp_path / "running")
    (tmp_path / "running" / "summary.json").unlink()  # a run still going: left out, listed
    (tmp_path / "notes").mkdir()  # not a run folder: ignored
    assert main(["analyse", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "folder" in out and "2 runs in 1 groups by phi" in out
    assert "not analysed (not finished): running" in out
    got = analyse_folder(tmp_path)
    one = analyse_folder(DATA)["alpha"]
    assert got["kind"] == "folder" and got["unfinished"] == ["running"]
    assert got["groups"][0]["n_runs"] == 2
    assert got["groups"][0]["alpha"]["value"] == pytest.approx(one["value"], rel=1e-12)
    # a sweep whose sweep.json is not written yet: its points/ are analysed the same way
    sweep = tmp_path / "sweep"
    shutil.copytree(DATA, sweep / "points" / "000-phi=0.9")
    assert analyse_folder(sweep)["n_runs"] == 1
    # only unfinished runs: a clear error naming the folder
    (tmp_path / "only").mkdir()
    shutil.copytree(tmp_path / "running", tmp_path / "only" / "r")
    assert main(["analyse", str(tmp_path / "only")]) == 2
    assert "none has finished" in capsys.readouterr().err


def test_neither_folder_exits_2(tmp_path, capsys):
    assert main(["analyse", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "neither a run folder" in err and str(tmp_path) in err
    assert main(["analyse", str(tmp_path / "nope")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "series.csv").write_text("")  # a run folder without rows: reasons, no crash
    assert main(["analyse", str(tmp_path), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["alpha"]["value"] is None and got["alpha"]["reason"]
