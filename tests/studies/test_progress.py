"""`foamlab accuracy` shows progress inside every run, the reference included: a bar redrawn in
place on a terminal, a line every few seconds in a log."""

import io
import json

from foamlab.cli import main
from foamlab.cli.accuracy import StudyProgress
from tests.scenes import tiny_coarsening


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_terminal_gets_the_running_runs_bar_redrawn_in_place():
    out = Terminal()
    p = StudyProgress(out, redraw=0.0)
    p.run_started({"done": 0, "total": 3, "label": "pc2 tol=1e-10"})
    for k in range(3):
        p.run_progress({"progress": 0.25 * (k + 1), "t_star": 1.5 * k, "N": 100 - k,
                        "steps": 1000 * k})
    p.run_started({"done": 1, "total": 3, "label": "pc2 tol=0.001"})
    p.finish()
    text = out.getvalue()
    assert text.startswith("[1/3] pc2 tol=1e-10")  # runs counted from 1
    assert text.count("\r[1/3] pc2 tol=1e-10") == 3  # redrawn in place while it runs
    assert " 75%" in text and "N=98" in text and "t*=3" in text and "[###############" in text
    assert "\n[2/3] pc2 tol=0.001" in text  # the next run on a new line
    assert text.endswith("\n")


def test_a_log_gets_a_line_every_interval_not_every_frame():
    out = io.StringIO()
    p = StudyProgress(out, every=3600.0)
    p.run_started({"done": 0, "total": 2, "label": "pc2 tol=1e-10"})
    for k in range(5):
        p.run_progress({"progress": 0.1 * k, "t_star": k, "N": 10, "steps": k})
    assert out.getvalue() == "[1/2] pc2 tol=1e-10\n"
    p.run_progress({"progress": 1.0, "t_star": 5.0, "N": 8, "steps": 9})
    p.run_started({"done": 1, "total": 2, "label": "euler dt=0.1"})
    # the run's last frame is shown once it ends, then the next run
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and lines[1].startswith("[1/2] pc2 tol=1e-10  [####")
    assert "100%" in lines[1] and "N=8" in lines[1] and lines[2] == "[2/2] euler dt=0.1"
    p.every = 0.0  # an interval passed: a line at once
    p.run_progress({"progress": 0.5, "t_star": 2.0, "N": 9, "steps": 7})
    assert "\r" not in out.getvalue() and out.getvalue().splitlines()[-1].startswith(
        "[2/2] euler dt=0.1  [##########..........]  50%")


def test_the_cli_reports_progress_inside_the_reference_run(tmp_path, monkeypatch):
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(tiny_coarsening("tiny progress", n=40, n_below=30)))
    err = Terminal()
    monkeypatch.setattr("sys.stderr", err)
    code = main(["accuracy", str(scene), "--out", str(tmp_path / "o"), "--tols", "1e-3",
                 "--dts", "", "--ref-tol", "1e-6"])
    assert code == 0
    text = err.getvalue()
    # the preparation, then the reference run with its bar (at least its final frame) before
    # the next run starts
    assert text.startswith("[0/2] preparation")
    ref = text.index("[1/2] pc2 tol=1e-06")
    nxt = text.index("[2/2] pc2 tol=0.001")
    assert "%  t*=" in text[ref:nxt] and "N=" in text[ref:nxt]
    assert "[2/2] done: 2 runs" in text
