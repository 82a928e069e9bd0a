"""Sweeps on a real lab (worker processes): a 2x2 sweep through the client matches local runs
bit for bit; a lab killed mid-sweep and started again neither loses nor duplicates a point."""

from __future__ import annotations

import foamlab
from foamlab.client import Client
from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import LabServer, small_scene, wait_for


def micro_scene(t_star: float = 1.0) -> dict:
    """Half a second of work."""
    return {"name": "micro", "seed": 1, "dim": 2, "n": 30, "phi": 0.9,
            "physics": {"epsilon": 0.05},
            "stages": [{"effects": ["elastic", "compress"],
                        "compress": {"phi_start": 0.5, "rate": 2.0}},
                       {"effects": ["elastic", "gas_film"], "until": {"t_star": t_star}}],
            "output": {"series_dt_star": 0.1, "snapshots": 1}}


def test_sweep_on_the_lab_matches_local_runs(lab):
    with Client(lab.url) as c:
        sw = c.submit_sweep(micro_scene(), {"phi": [0.86, 0.9], "seed": [1, 2]})
        assert len(sw["jobs"]) == 4
        done = c.wait(sw, timeout=120)
        assert done["status"] == "completed", done
        table = c.sweep_table(sw["id"])
        assert [r["seed"] for r in table] == [1, 2, 1, 2]
        for point in done["jobs"]:
            got = c.series(point["job_id"])
            scene = {**micro_scene(), **point["values"]}
            ref = foamlab.run(scene)
            for col in SERIES_COLUMNS:
                assert got[col].tolist() == [r[col] for r in ref.rows], col
        c.delete_sweep(sw["id"])
        assert all(s["id"] != sw["id"] for s in c.sweeps())


def test_lab_restart_mid_sweep_keeps_every_point_once(tmp_path):
    data = tmp_path / "data"
    env = {"FOAMLAB_CHECKPOINT_EVERY": "1"}
    base = small_scene(n=300, n_below=100)
    base["probes"] = {}
    grid = {"seed": [5, 6, 7]}
    server = LabServer(data, workers=1, env=env).start()
    try:
        with Client(server.url) as c:
            sw = c.submit_sweep(base, grid)
            wait_for(lambda: any(j["checkpoint_at"] for j in
                                 (c.job(p["job_id"]) for p in sw["jobs"])),
                     timeout=90, what="a checkpoint of a point")
            before = c.sweep(sw["id"])
            assert before["counts"]["running"] == 1 and before["counts"]["queued"] >= 1
        server.kill()
    finally:
        server.stop()
    server2 = LabServer(data, workers=1, env=env).start()
    try:
        with Client(server2.url) as c:
            done = c.wait_sweep(sw["id"], timeout=240)
            assert done["status"] == "completed", done
            assert [p["job_id"] for p in done["jobs"]] == [p["job_id"] for p in sw["jobs"]]
            assert len(c.jobs()) == 3  # no point queued twice
            resumed = [p for p in done["jobs"] if p["attempts"] == 2]
            assert len(resumed) == 1
            for p in done["jobs"]:
                s = c.series(p["job_id"])
                assert len(s["t"]) == c.job(p["job_id"])["summary"]["rows"]
            # the interrupted point resumed bit-identically
            p = resumed[0]
            ref = foamlab.run({**base, **p["values"]})
            got = c.series(p["job_id"])
            assert got["N"].tolist() == [r["N"] for r in ref.rows]
            assert got["mean_R"].tolist() == [r["mean_R"] for r in ref.rows]
    finally:
        server2.stop()
