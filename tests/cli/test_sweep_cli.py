"""``foamlab sweep``: one run folder per point plus sweep.json/sweep.csv, on local processes
and on a Dask cluster (a real ``distributed.LocalCluster``), bit-identical to each other and
to ``foamlab.run``; bad arguments exit 2 with the reason."""

from __future__ import annotations

import csv
import json

import pytest

import foamlab
from foamlab.cli.main import main
from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.io.rundir import format_value
from tests.service.live.test_sweeps_live import micro_scene

GRID = {"phi": [0.86, 0.9], "seed": [1, 2]}
FOLDERS = ["000-phi=0.86_seed=1", "001-phi=0.86_seed=2", "002-phi=0.9_seed=1",
           "003-phi=0.9_seed=2"]


@pytest.fixture()
def inputs(tmp_path):
    base, grid = tmp_path / "base.json", tmp_path / "grid.json"
    base.write_text(json.dumps(micro_scene(0.5)))
    grid.write_text(json.dumps(GRID))
    return base, grid


def sweep(base, grid, out, *extra) -> int:
    return main(["sweep", str(base), "--grid", str(grid), "--out", str(out), "--quiet",
                 *extra])


def check_folder(out):
    assert sorted(p.name for p in (out / "points").iterdir()) == FOLDERS
    for name in FOLDERS:
        assert {"scene.json", "series.csv", "summary.json"} <= {
            p.name for p in (out / "points" / name).iterdir()}
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["grid"] == GRID and doc["count"] == 4
    assert [p["run"] for p in doc["points"]] == [f"points/{n}" for n in FOLDERS]
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["phi"], r["seed"], r["status"]) for r in rows] == [
        ("0.86", "1", "completed"), ("0.86", "2", "completed"), ("0.9", "1", "completed"),
        ("0.9", "2", "completed")]
    for r, p in zip(rows, doc["points"], strict=True):
        summary = json.loads((out / p["run"] / "summary.json").read_text())
        assert int(r["n_final"]) == summary["n_final"]


def test_local_and_dask_sweeps_are_bit_identical(inputs, tmp_path):
    from distributed import LocalCluster

    base, grid = inputs
    assert sweep(base, grid, tmp_path / "local", "--workers", "2") == 0
    check_folder(tmp_path / "local")
    with LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                      dashboard_address=":0") as cluster:
        assert sweep(base, grid, tmp_path / "dask", "--scheduler",
                     cluster.scheduler_address) == 0
    check_folder(tmp_path / "dask")
    for name in FOLDERS:
        a = (tmp_path / "local" / "points" / name / "series.csv").read_bytes()
        b = (tmp_path / "dask" / "points" / name / "series.csv").read_bytes()
        assert a == b, name
    # and equal to a plain run of the point's scene
    ref = foamlab.run({**micro_scene(0.5), "phi": 0.9, "seed": 2})
    with open(tmp_path / "dask" / "points" / FOLDERS[3] / "series.csv", newline="") as f:
        got = list(csv.DictReader(f))
    assert [[r[c] for c in SERIES_COLUMNS] for r in got] == \
        [[format_value(r[c]) for c in SERIES_COLUMNS] for r in ref.rows]


def test_bad_arguments_exit_2(inputs, tmp_path, capsys):
    base, grid = inputs
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"physics.epsilon": [0.1, -1], "phi": [0.9]}))
    assert sweep(base, bad, tmp_path / "o1") == 2
    assert "grid.physics.epsilon[1]" in capsys.readouterr().err
    assert sweep(base, tmp_path / "missing.json", tmp_path / "o2") == 2
    assert "not found" in capsys.readouterr().err
    bad.write_text("{")
    assert sweep(base, bad, tmp_path / "o3") == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert sweep(base, grid, tmp_path / "o4", "--workers", "0") == 2
    assert "--workers" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in ("o1", "o2", "o3", "o4"))
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert sweep(base, grid, out) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["sweep", str(base), "--out", str(out)]) == 2  # --grid is required
    assert sweep(base, grid, tmp_path / "o5", "--scheduler", "tcp://127.0.0.1:1") == 2
    assert "cannot connect" in capsys.readouterr().err
    # nothing ran: no folder is left that the same command, with the cluster up, would refuse
    assert not (tmp_path / "o5").exists()
    (tmp_path / "o6").mkdir()
    assert sweep(base, grid, tmp_path / "o6", "--scheduler", "tcp://127.0.0.1:1") == 2
    assert (tmp_path / "o6").is_dir() and not any((tmp_path / "o6").iterdir())


def test_a_stopped_sweep_resumes_keeping_the_points_that_ended(inputs, tmp_path, capsys):
    """--resume after a stop: the points with a summary are kept as they are, one left
    without (stopped mid-run) runs again from its start and ends bit-identical; another grid
    or --force with it is refused."""
    base, grid = inputs
    out = tmp_path / "s"
    assert sweep(base, grid, out, "--workers", "1") == 0
    kept = out / "points" / FOLDERS[0]
    redo = out / "points" / FOLDERS[3]
    kept_bytes = (kept / "series.csv").read_bytes()
    series = (redo / "series.csv").read_bytes()
    (redo / "summary.json").unlink()  # as a run stopped in its middle leaves it
    (redo / "series.csv").write_bytes(series[: len(series) // 2])
    (kept / "marker.txt").write_text("kept")
    (out / "sweep.csv").unlink()
    assert sweep(base, grid, out, "--workers", "1") == 2  # without --resume: not empty
    assert "--resume to continue it" in capsys.readouterr().err
    assert main(["sweep", str(base), "--grid", str(grid), "--out", str(out), "--resume",
                 "--workers", "1"]) == 0
    assert "3 of 4 points had ended; 1 to run" in capsys.readouterr().err
    assert (kept / "marker.txt").read_text() == "kept"
    assert (kept / "series.csv").read_bytes() == kept_bytes
    assert (redo / "series.csv").read_bytes() == series and (redo / "summary.json").is_file()
    check_folder(out)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**GRID, "seed": [1, 3]}))
    assert sweep(base, other, out, "--resume") == 2
    assert "the grid differs" in capsys.readouterr().err
    assert sweep(base, grid, out, "--resume", "--force") == 2
    assert sweep(base, grid, tmp_path / "none", "--resume") == 2
    assert "no sweep to resume" in capsys.readouterr().err
