"""The run folder: what RunWriter writes, RunFolder reads back unchanged (the reader of
`foamlab report`); a folder that is not a run folder is named as such."""

import numpy as np
import pytest

from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.io.rundir import RunFolder, RunFolderError, RunWriter, read_series_csv
from foamlab.runner import stream
from tests.scenes import tiny_coarsening


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    scene = tiny_coarsening("rundir scene", n=40, n_below=35)
    scene["output"].update(snapshots=3, radius_pdf={"bins": 8})
    out = tmp_path_factory.mktemp("rundir") / "run"
    writer = RunWriter(out, scene)
    frames = []
    for fr in stream(scene):
        frames.append(fr)
        writer.add(fr)
    return out, scene, frames


def test_reader_returns_what_the_writer_got(run):
    out, scene, frames = run
    folder = RunFolder(out)
    rows = [f.data["row"] for f in frames if f.kind == "series"]
    series = folder.series()
    assert list(series) == SERIES_COLUMNS
    for c in SERIES_COLUMNS:
        np.testing.assert_array_equal(series[c], np.array([r[c] for r in rows], dtype=float))
    assert folder.scene()["name"] == scene["name"]
    done = [f.data for f in frames if f.kind == "done"][0]
    assert folder.summary()["n_final"] == done["n_final"] == int(series["N"][-1])
    snaps = folder.snapshot_files()
    assert [p.name for p in snaps] == [f"snapshot_{k:04d}.npz" for k in range(3)]
    assert len(folder.radius_pdfs()) == 3 and folder.gstar() == []


def test_series_reader_reads_every_column_and_marks_non_numbers(tmp_path):
    p = tmp_path / "series.csv"
    p.write_text("t,N,extra\n0.0,10,a\n1.5,9,\n")
    s = read_series_csv(p)
    assert list(s) == ["t", "N", "extra"]
    np.testing.assert_array_equal(s["N"], [10.0, 9.0])
    assert np.isnan(s["extra"]).all()
    (tmp_path / "empty.csv").write_text("t,N\n")
    assert read_series_csv(tmp_path / "empty.csv") == {}


def test_not_a_run_folder(tmp_path):
    with pytest.raises(RunFolderError, match="not a folder"):
        RunFolder(tmp_path / "missing")
    with pytest.raises(RunFolderError, match="series.csv"):
        RunFolder(tmp_path)
    (tmp_path / "series.csv").write_text("t\n0\n")
    (tmp_path / "summary.json").write_text("{oops")
    with pytest.raises(RunFolderError, match="not valid JSON"):
        RunFolder(tmp_path).summary()
