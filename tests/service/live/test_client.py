"""foamlab.client.Client against the shared lab."""

from __future__ import annotations

import numpy as np
import pytest

from foamlab.client import Client, LabError
from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import small_scene


def test_client_submit_follow_resume_and_fetch(lab, tmp_path):
    with Client(lab.url) as c:
        assert c.health()["status"] == "ok" and "quick" in c.presets()
        job = c.submit(small_scene(seed=1))
        events = []
        for ev in c.events(job["id"]):
            events.append(ev)
            if len(events) == 5:
                break  # drop the connection ...
        events += list(c.events(job["id"], last_event_id=events[-1].id))  # ... and resume
        assert events[-1].event == "done"
        ids = [e.id for e in events]
        assert ids == sorted(set(ids))
        assert c.wait(job["id"], timeout=60)["status"] == "completed"
        s = c.series(job["id"])
        assert set(s) == set(SERIES_COLUMNS) and s["N"].dtype == np.int64
        streamed = [e.data["row"]["mean_R_over_R_in"] for e in events if e.event == "series"]
        np.testing.assert_array_equal(s["mean_R_over_R_in"], streamed)
        snap = c.snapshot(job["id"], -1)
        assert snap["positions"].shape == (len(snap["radii"]), 2)
        last = [e for e in events if e.event == "snapshot"][-1].snapshot()
        np.testing.assert_array_equal(last["positions"], snap["positions"].astype(np.float32))
        g = c.gstar(job["id"])
        assert g and g[0]["g_prime"].shape == g[0]["omega"].shape
        path = c.archive(job["id"], tmp_path / "run.zip")
        again = c.import_archive(path)
        np.testing.assert_array_equal(c.series(again["id"])["t"], s["t"])
        with pytest.raises(LabError) as err:
            c.submit({"n": -1})
        assert err.value.status == 422 and err.value.detail[0]["field"] == "n"
        with pytest.raises(LabError):
            c.job("0" * 32)


def test_client_accuracy_study_and_delete(lab):
    from .test_accuracy_jobs import TINY

    with Client(lab.url) as c:
        job = c.submit_accuracy(TINY, tols=[1e-3], dts=[], ref_tol=1e-6)
        assert job["kind"] == "accuracy"
        assert c.wait(job["id"], timeout=60)["status"] == "completed"
        rows = c.accuracy(job["id"])
        assert [r["role"] for r in rows] == ["reference", "tol"] and rows[0]["err_N"] == 0.0
        c.delete(job["id"])
        with pytest.raises(LabError) as err:
            c.job(job["id"])
        assert err.value.status == 404
