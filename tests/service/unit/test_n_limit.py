"""The lab and the CLI share one n limit (FOAMLAB_MAX_N), named with its value in the error."""

from __future__ import annotations

from tests.support.lab import small_scene


def test_lab_names_the_n_limit_with_its_value(client, monkeypatch):
    monkeypatch.setenv("FOAMLAB_MAX_N", "100")
    r = client.post("/api/jobs", json=small_scene(n=300))
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert {"field": "n", "msg": "at most 100 (FOAMLAB_MAX_N); got 300"} in [
        {"field": d["field"], "msg": d["msg"]} for d in detail], detail
    r = client.post("/api/accuracy", json={"scene": small_scene(n=300)})
    assert r.status_code == 422 and "at most 100 (FOAMLAB_MAX_N)" in r.text
    listed = {"initial": {"box": [1, 1], "positions": [[0.5, 0.5]] * 101,
                          "radii": [0.01] * 101}}
    r = client.post("/api/jobs", json=listed)
    assert r.status_code == 422 and "at most 100 (FOAMLAB_MAX_N)" in r.text
