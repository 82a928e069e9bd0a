"""Sweeps on the Dask executor: a 2x2 sweep runs on a real ``LocalCluster`` and matches local
execution bit for bit (series of every point against ``foamlab.run``), every point records the
Dask worker it ran on, and cancelling a sweep stops its running and its queued points."""

from __future__ import annotations

import time

import pytest

import foamlab
from foamlab.client import Client
from foamlab.engine.observables import SERIES_COLUMNS
from tests.service.live.test_sweeps_live import micro_scene
from tests.support.lab import long_scene, small_scene, wait_for

from .conftest import dask_lab

pytestmark = pytest.mark.timeout(300)


def test_two_by_two_sweep_on_dask_matches_local_runs(tmp_path, cluster):
    lab = dask_lab(tmp_path / "data", cluster).start()
    addresses = set(cluster[0].scheduler_info["workers"])
    try:
        with Client(lab.url) as c:
            sw = c.submit_sweep(micro_scene(), {"phi": [0.86, 0.9], "seed": [1, 2]})
            done = c.wait(sw, timeout=180)
            assert done["status"] == "completed", done
            runs = {p["job_id"]: (p["values"], c.series(p["job_id"]), c.job(p["job_id"]))
                    for p in done["jobs"]}
    finally:
        lab.stop()
    assert len(runs) == 4
    for values, got, job in runs.values():
        assert job["executor"] == "dask"
        assert job["worker"].split(" ")[0] in addresses, job["worker"]
        ref = foamlab.run({**micro_scene(), **values})
        for col in SERIES_COLUMNS:
            assert got[col].tolist() == [r[col] for r in ref.rows], (values, col)


def test_cancel_of_a_sweep_stops_running_and_queued_points_on_dask(tmp_path, cluster):
    lab = dask_lab(tmp_path / "data", cluster).start()
    try:
        with Client(lab.url) as c:
            base = long_scene(seed=1)
            sw = c.submit_sweep(base, {"seed": [1, 2, 3, 4]})  # 2 run on Dask, 2 wait
            wait_for(lambda: c.sweep(sw["id"])["counts"]["running"] == 2, timeout=60,
                     what="two points running on the cluster")
            t0 = time.monotonic()
            c.cancel_sweep(sw["id"])
            done = c.wait_sweep(sw["id"], timeout=30)
            took = time.monotonic() - t0
            assert done["status"] == "cancelled", done
            assert done["counts"]["cancelled"] == 4, done["counts"]
            assert took < 10, took
            wait_for(lambda: not any(
                str(k).startswith("foamlab-") for ks in cluster[1].processing().values()
                for k in ks), timeout=15, what="no lab task left on the cluster")
    finally:
        lab.stop()


def test_lab_restart_mid_sweep_on_dask_keeps_every_point_once(tmp_path, cluster):
    """The lab killed while a sweep's points run on the cluster: the restarted lab finishes
    every point exactly once, the interrupted ones resumed from their checkpoints, with series
    bit-identical to uninterrupted runs."""
    data = tmp_path / "data"
    base = small_scene(n=500, n_below=150)
    base["probes"] = {}
    lab = dask_lab(data, cluster).start()
    try:
        with Client(lab.url) as c:
            sw = c.submit_sweep(base, {"seed": [5, 6, 7]})
            wait_for(lambda: any(c.job(p["job_id"])["checkpoint_at"] for p in sw["jobs"]),
                     timeout=90, what="a checkpoint of a point")
            before = c.sweep(sw["id"])
            assert before["counts"]["running"] == 2 and before["counts"]["queued"] == 1
        lab.kill()
    finally:
        lab.stop()
    wait_for(lambda: not any(str(k).startswith("foamlab-")
                             for ks in cluster[1].processing().values() for k in ks),
             timeout=20, what="the old lab's tasks stop")
    lab2 = dask_lab(data, cluster).start()
    try:
        with Client(lab2.url) as c:
            done = c.wait_sweep(sw["id"], timeout=240)
            assert done["status"] == "completed", done
            assert [p["job_id"] for p in done["jobs"]] == [p["job_id"] for p in sw["jobs"]]
            assert len(c.jobs()) == 3  # no point queued twice
            assert any(p["attempts"] == 2 for p in done["jobs"])  # resumed, not restarted
            got = {p["job_id"]: (p["values"], c.series(p["job_id"]), c.job(p["job_id"]))
                   for p in done["jobs"]}
    finally:
        lab2.stop()
    for values, series, job in got.values():
        assert job["executor"] == "dask"
        ref = foamlab.run({**base, **values})
        for col in SERIES_COLUMNS:
            assert series[col].tolist() == [r[col] for r in ref.rows], (values, col)
