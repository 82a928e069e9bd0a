"""Scene validation names the bad field; the CLI writes docs/model.md §6 outputs and exits 2 on bad
input."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from foamlab.cli import main
from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.scene import SceneError, load_scene, scene_schema

BAD = [
    ({"n": 0}, "n"),
    ({"phi": 1.0}, "phi"),
    ({"phi": -0.1}, "phi"),
    ({"fi": 0.9}, "fi"),
    ({"radius": {"mean": 0.006, "cv": -1}}, "radius.cv"),
    ({"integrator": {"method": "pc2", "tol": 0}}, "integrator.tol"),
    ({"integrator": {"method": "rk4"}}, "integrator.method"),
    ({"integrator": {"method": "euler"}}, "integrator"),
    ({"stages": [{"effects": ["elastik"], "until": {"t": 1}}]}, "stages[0].effects[0]"),
    ({"stages": [{"effects": ["elastic"]}]}, "stages[0].until"),
    ({"stages": [{"effects": ["elastic"], "until": {}}]}, "stages[0].until"),
    ({"stages": [{"effects": ["elastic"], "until": {"t": 1},
                  "compress": {"rate": 1}}]}, "stages[0].compress"),
    ({"stages": [{"effects": ["elastic", "shear"], "until": {"t": 1}}]}, "stages[0].shear"),
    ({"stages": [{"effects": ["elastic", "elastic"], "until": {"t": 1}}]}, "stages[0].effects"),
    ({"n": 10**9}, "n"),
    ({"initial": {"box": [1, 1], "positions": [[0.5, 0.5]], "radii": [0.1, 0.2]}},
     "initial"),
    ({"initial": {"box": [1, 1], "positions": [[0.5, 0.5]], "radii": [-0.1]}},
     "initial.radii[0]"),
    ({"initial": {"box": [1, 1], "positions": [[0.5, 0.5, 0.5]], "radii": [0.1]}}, "initial"),
    ({"physics": {"epsilon": 0}, "stages": [{"effects": ["gas_film"], "until": {"t": 1}}]},
     "stages[0]"),
    ({"output": {"snapshots": -1}}, "output.snapshots"),
    ({"probes": {"gstar": {"at_t_star": []}}}, "probes.gstar.at_t_star"),
    ({"probes": {"gstar": {"at_t_star": [1], "omega": {"min": 1, "max": 0.1}}}},
     "probes.gstar.omega"),
]


@pytest.mark.parametrize("data,field", BAD)
def test_invalid_scene_names_the_field(data, field):
    with pytest.raises(SceneError) as exc:
        load_scene(data)
    locs = [loc for loc, _ in exc.value.errors]
    assert any(loc == field or loc.startswith(field) for loc in locs), locs


def test_max_n_is_configurable():
    with pytest.raises(SceneError):
        load_scene({"n": 101}, max_n=100)
    assert load_scene({"n": 100}, max_n=100).n == 100


def test_explicit_initial_state_sets_n_phi_dim():
    sc = load_scene({"initial": {"box": [1, 2], "positions": [[0.1, 0.2], [0.5, 0.5]],
                                 "radii": [0.1, 0.2]}})
    assert sc.n == 2 and sc.dim == 2
    assert sc.phi == pytest.approx(np.pi * (0.01 + 0.04) / 2)


def test_schema_is_json_and_lists_the_effects():
    s = json.dumps(scene_schema())
    for name in ("elastic", "gas_film", "gas_bulk", "compress"):
        assert name in s


def test_cli_writes_series_summary_snapshots(tmp_path):
    sc = {"name": "cli test", "n": 80, "phi": 0.9, "seed": 2, "physics": {"epsilon": 0.05},
          "stages": [{"effects": ["elastic"], "until": {"t": 20}},
                     {"effects": ["elastic", "gas_film"], "until": {"t_star": 2}}],
          "output": {"series_dt_star": 0.5, "series_dt": 5.0, "snapshots": 3,
                     "radius_pdf": {"bins": 10}}}
    f = tmp_path / "scene.json"
    f.write_text(json.dumps(sc))
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0
    with open(out / "series.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == SERIES_COLUMNS
    assert float(rows[1][0]) == 0.0 and len(rows) > 6
    summary = json.loads((out / "summary.json").read_text())
    for key in ("provenance", "wall_s", "stop_reason", "integrator", "seed"):
        assert key in summary
    assert summary["provenance"]["numpy"] and summary["provenance"]["numba"]
    assert summary["integrator"]["accepted"] > 0
    snaps = sorted((out / "snapshots").glob("*.npz"))
    assert len(snaps) == 3
    with np.load(snaps[-1]) as z:
        assert z["positions"].shape == (len(z["radii"]), 2)
    pdf = json.loads((out / "radius_pdf.json").read_text())
    assert len(pdf) == 3 and len(pdf[0]["density"]) == 10


def test_cli_invalid_scene_exits_2_and_names_the_field(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"n": 10, "phi": 1.5}))
    p = subprocess.run([sys.executable, "-m", "foamlab.cli", "run", str(f), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 2
    assert "phi" in p.stderr


@pytest.mark.parametrize("content,needle", [("{not json", "not valid JSON"),
                                            (None, "not found")])
def test_cli_unreadable_scene_file_exits_2(tmp_path, content, needle, capsys):
    f = tmp_path / "s.json"
    if content is not None:
        f.write_text(content)
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err


def test_python_dash_m_foamlab_is_the_foamlab_command(tmp_path):
    """``python -m foamlab`` runs the CLI: its listing, and its exit code on bad input."""
    p = subprocess.run([sys.executable, "-m", "foamlab", "presets"], capture_output=True,
                       text=True)
    assert p.returncode == 0 and "quick-3d" in p.stdout
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"n": 10, "phi": 1.5}))
    p = subprocess.run([sys.executable, "-m", "foamlab", "run", str(f), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 2 and "phi" in p.stderr
