"""The CLI's small promises: an empty scene file is called empty; one n limit named with its
value (CLI and lab alike); stages numbered from 1; `foamlab presets` lists sizes and run times;
`--out` is not run into blindly."""

from __future__ import annotations

import json

import pytest

from foamlab.cli import main
from foamlab.cli.common import ProgressBar
from foamlab.scene.presets import PRESETS

TINY = {"name": "tiny", "n": 40, "phi": 0.9, "seed": 3,
        "stages": [{"effects": ["elastic"], "until": {"t": 2}}],
        "output": {"series_dt": 1.0, "snapshots": 2}}


@pytest.mark.parametrize("content", ["", "  \n\t\n"])
def test_empty_scene_file_is_reported_as_empty(tmp_path, capsys, content):
    f = tmp_path / "s.json"
    f.write_text(content)
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "is empty" in err and "not valid JSON" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["run", "sweep", "accuracy"])
def test_a_scene_file_and_a_preset_together_are_refused(tmp_path, capsys, command):
    """Both a SCENE.json and --preset: exit 2 naming both, nothing run (the preset used to
    win silently)."""
    f = tmp_path / "s.json"
    f.write_text(json.dumps(TINY))
    grid = tmp_path / "g.json"
    grid.write_text(json.dumps({"seed": [1, 2]}))
    extra = ["--grid", str(grid)] if command == "sweep" else []
    out = tmp_path / "o"
    assert main([command, str(f), "--preset", "quick", *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not both" in err and "s.json" in err and "quick" in err
    assert not out.exists() or not any(out.iterdir())


def test_n_limit_is_named_with_its_value_in_the_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FOAMLAB_MAX_N", "100")
    f = tmp_path / "s.json"
    f.write_text(json.dumps({**TINY, "n": 300}))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "n: at most 100 (FOAMLAB_MAX_N); got 300" in capsys.readouterr().err


def test_progress_numbers_stages_from_one():
    bar = ProgressBar(True, stages=3)
    line = bar.line({"progress": 0.5, "stage": 0, "N": 300, "t_star": 0.0}, 1.0)
    assert "stage 1/3" in line
    assert "stage 3/3" in bar.line({"progress": 0.9, "stage": 2, "N": 99, "t_star": 4.0}, 2.0)
    assert "stage 2 " in ProgressBar(True).line(
        {"progress": 0.5, "stage": 1, "N": 1, "t_star": 0.0}, 1.0)


def test_presets_lists_dim_n_phi_and_expected_run_time(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ["name", "dim", "n", "phi"] and "expected run time" in out[0]
    rows = {line.split()[0]: line for line in out[1:] if line.split()[0] in PRESETS}
    assert set(rows) == set(PRESETS)
    cells = rows["quick"].split()
    assert cells[1:4] == ["2", "300", "0.90"] and cells[4] == "~4" and cells[5] == "s"
    assert rows["quick-3d"].split()[1:4] == ["3", "400", "0.75"]
    assert "3000" in rows["paper-phi-0.90"] and "min" in rows["paper-phi-0.90"]


def test_existing_out_is_refused_without_force_and_cleared_with_it(tmp_path, capsys):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(TINY))
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0
    assert main(["report", str(out), "--quiet"]) == 0
    (out / "notes.txt").write_text("mine")
    (out / "snapshots" / "snapshot_0099.npz").write_bytes(b"stale")
    capsys.readouterr()
    # not empty: refused (exit 2), nothing touched
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is not empty" in err and "--force" in err
    assert (out / "report.html").is_file()
    # --force: foamlab's files go (the stale report and snapshot too), the user's stay
    assert main(["run", str(f), "--out", str(out), "--quiet", "--force"]) == 0
    assert not (out / "report.html").exists()
    assert not (out / "snapshots" / "snapshot_0099.npz").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "series.csv").is_file() and (out / "summary.json").is_file()
    # an empty existing folder needs no --force
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["run", str(f), "--out", str(empty), "--quiet"]) == 0


def test_a_quasistatic_run_is_told_its_cost():
    from foamlab.cli.run import quasistatic_note
    from foamlab.scene import load_scene

    gas = [{"effects": ["elastic", "gas_film"], "until": {"t_star": 0.1}}]
    scene = {**TINY, "physics": {"epsilon": 1e-3}, "stages": gas}
    assert quasistatic_note(load_scene(scene)) is None
    note = quasistatic_note(load_scene({**scene, "integrator": {"method": "quasistatic"}}))
    assert note and "8x a pc2 run" in note and "docs/engine.md" in note
    per_stage = [{**gas[0], "integrator": {"method": "quasistatic"}}]
    assert quasistatic_note(load_scene({**scene, "stages": per_stage})) == note


@pytest.mark.parametrize("argv,named", [
    (["accuracy", "--tols", "-1e-3", "--out", "{out}"],
     "--tols: value 1: must be a number in (0, 1)"),
    (["accuracy", "--tols", "1e-3,-1e-4", "--out", "{out}"], "--tols: value 2"),
    (["accuracy", "--dts", "-.5", "--out", "{out}"], "--dts: value 1"),
    (["run", "--preset", "quick", "--threads", "-2", "--out", "{out}"], "--threads:"),
])
def test_a_negative_value_reaches_the_options_own_check(tmp_path, capsys, argv, named):
    """A negative value written as the next word ("--tols -1e-3") is the option's value, so
    the option's own check names it and the reason, instead of argparse's "expected one
    argument"; nothing is written."""
    out = tmp_path / "out"
    assert main([a.format(out=out) for a in argv]) == 2
    err = capsys.readouterr().err
    assert named in err and "expected one argument" not in err
    assert not out.exists()


def test_a_negative_word_after_a_flag_stays_a_word(capsys):
    """Only options that take a value are joined: after the flag --quiet, "-5" is still a
    word of its own (here the scene argument, refused beside --preset)."""
    assert main(["run", "--quiet", "-5", "--preset", "quick", "--out", "x"]) == 2
    assert "got '-5' and --preset quick" in capsys.readouterr().err
