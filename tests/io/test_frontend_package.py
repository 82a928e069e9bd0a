"""The dashboard ships in the wheel (``foamlab/_frontend``) and is found from a plain install."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from foamlab.io.assets import PLOTLY_URL, frontend_dir, plotly_js_path

ROOT = Path(__file__).resolve().parents[2]


def test_source_tree_paths():
    d = frontend_dir()
    assert (d / "index.html").is_file() and (d / "js" / "plots.js").is_file()
    assert plotly_js_path().name == "plotly.min.js" and plotly_js_path().stat().st_size > 1e6
    assert PLOTLY_URL in (d / "index.html").read_text()


@pytest.mark.timeout(300)
def test_wheel_carries_the_dashboard(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                          "-q", "-w", str(tmp_path / "w")],
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    (wheel,) = (tmp_path / "w").glob("foamlab-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in frontend_dir().rglob("*"):
        if f.is_file() and f.suffix in (".html", ".css", ".js"):
            rel = f.relative_to(frontend_dir()).as_posix()
            assert f"foamlab/_frontend/{rel}" in names, rel
    # a plain (non-editable) install finds it: unpack into a folder that shadows the checkout
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    code = ("import json, foamlab, foamlab.io.assets as f, foamlab.service.dashboard as s;"
            "print(json.dumps([foamlab.__file__, str(f.frontend_dir()), str(s.frontend_dir()),"
            " str(f.plotly_js_path())]))")
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    mod, front, service_front, plotly = json.loads(out.stdout)
    assert mod.startswith(str(target))
    assert front == str(target / "foamlab" / "_frontend")
    assert service_front == front
    assert Path(plotly).is_file()
