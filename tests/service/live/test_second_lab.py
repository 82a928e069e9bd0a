"""A second ``foamlab serve`` on a data folder in use says so in one line and exits non-zero
(it used to print where the lab is and a long traceback first)."""

from __future__ import annotations

import subprocess

from foamlab.service.launcher import FOAMLAB, free_port


def test_second_lab_on_the_same_folder_says_only_that(lab):
    proc = subprocess.run(
        [FOAMLAB, "serve", "--data", str(lab.data_dir), "--port", str(free_port()),
         "--workers", "1"], capture_output=True, text=True, timeout=60, env=lab.env)
    err = proc.stderr.strip()
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "the lab is at" not in err, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("foamlab: error: another foamlab lab (pid ")
    assert str(lab.data_dir.resolve()) in err and "--data" in err
    assert lab.api("GET", "/api/health").status_code == 200  # the first lab is untouched


def test_a_port_in_use_is_said_in_one_line(lab, tmp_path):
    """``--port`` of a running lab, another data folder: one line naming the port, exit 1,
    no "the lab is at" for an address another program answers, no uvicorn traceback."""
    proc = subprocess.run(
        [FOAMLAB, "serve", "--data", str(tmp_path / "other"), "--port", str(lab.port),
         "--workers", "1"], capture_output=True, text=True, timeout=60, env=lab.env)
    err = proc.stderr.strip()
    assert proc.returncode == 1, err
    assert len(err.splitlines()) == 1 and "the lab is at" not in err, err
    assert err.startswith(f"foamlab: error: --port {lab.port}: ") and "in use" in err, err
    assert not (tmp_path / "other").exists()  # a refused lab makes no data folder
    assert lab.api("GET", "/api/health").status_code == 200
