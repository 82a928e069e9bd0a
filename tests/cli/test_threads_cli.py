"""``foamlab run --threads K``: the scene's resources.threads, recorded in the run folder and
the provenance; the results do not change; a count the machine cannot give exits 2 naming the
option and the limit (nothing written)."""

import json

import numba
import pytest

from foamlab.cli import main
from foamlab.engine.parallel import max_threads, threaded, threads, use_threads
from foamlab.provenance import provenance

SCENE = {"name": "threads", "n": 60, "phi": 0.9, "seed": 3,
         "physics": {"epsilon": 0.02},
         "integrator": {"method": "pc2", "tol": 1e-5},
         "stages": [{"effects": ["elastic", "gas_film"], "until": {"steps": 60}}],
         "output": {"snapshots": 2, "series_dt_star": 0.01}}


def _run(tmp_path, name, *extra):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCENE))
    out = tmp_path / name
    code = main(["run", str(f), "--out", str(out), "--quiet", *extra])
    return code, out


def test_threads_are_recorded_and_change_nothing(tmp_path):
    k = min(2, max_threads())
    c1, one = _run(tmp_path, "one")
    ck, many = _run(tmp_path, "many", "--threads", str(k))
    assert c1 == ck == 0
    s1 = json.loads((one / "summary.json").read_text())
    sk = json.loads((many / "summary.json").read_text())
    assert s1["provenance"]["threads"] == 1 and sk["provenance"]["threads"] == k
    assert json.loads((many / "scene.json").read_text())["resources"] == {"threads": k}
    assert json.loads((one / "scene.json").read_text())["resources"] == {"threads": 1}
    assert (one / "series.csv").read_bytes() == (many / "series.csv").read_bytes()


@pytest.mark.parametrize("bad", ["0", str(max_threads() + 1)])
def test_threads_beyond_the_machine_exit_2(tmp_path, capsys, bad):
    code, out = _run(tmp_path, "x", "--threads", bad)
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "--threads" in err and f"at most {max_threads()}" in err


def test_scene_threads_beyond_the_machine_exit_2(tmp_path, capsys):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({**SCENE, "resources": {"threads": max_threads() + 1}}))
    assert main(["run", str(f), "--out", str(tmp_path / "y"), "--quiet"]) == 2
    assert "resources.threads" in capsys.readouterr().err


def test_use_threads_sets_and_restores():
    before = numba.get_num_threads()
    with use_threads(1):  # one thread: the serial kernels, numba's pool untouched
        assert threads() == 1 and provenance()["threads"] == 1
        assert not threaded(10**9, 1)
        with use_threads(max_threads()):
            assert numba.get_num_threads() == max_threads() == threads()
            assert provenance()["threads"] == max_threads()
        assert threads() == 1
    assert numba.get_num_threads() == before
    with pytest.raises(ValueError, match="resources.threads: at most"):
        use_threads(max_threads() + 1)
