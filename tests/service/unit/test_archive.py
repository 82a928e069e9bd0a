"""Importing an archive treats the zip as untrusted: each malformed one gets 422 naming what
is wrong, and no job (nor file) is created."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import small_scene

SERIES = ",".join(SERIES_COLUMNS) + "\r\n" + ",".join("1" for _ in SERIES_COLUMNS) + "\r\n"
SUMMARY = {"ok": True, "stop_reason": "completed"}


def npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


SNAPSHOT = dict(positions=np.zeros((2, 2)), radii=np.ones(2), ids=np.arange(2), box=np.ones(2),
                tilt=np.asarray(0.0), t=np.asarray(0.0), t_star=np.asarray(0.0))


def zipped(members: dict[str, bytes | str]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def run_folder(**changes) -> dict:
    members = {"scene.json": json.dumps(small_scene()), "series.csv": SERIES,
               "summary.json": json.dumps(SUMMARY),
               "snapshots/snapshot_0000.npz": npz(**SNAPSHOT)}
    members.update(changes)
    return {k: v for k, v in members.items() if v is not None}


BAD = [
    ("not a zip", b"PK\x03\x04 not a zip", "not a zip file"),
    ("no series.csv", zipped(run_folder(**{"series.csv": None})), "no single series.csv"),
    ("two series.csv", zipped({**run_folder(), "b/series.csv": SERIES}), "no single series.csv"),
    ("series columns", zipped(run_folder(**{"series.csv": "t,N\r\n1,2\r\n"})), "columns"),
    ("series numbers", zipped(run_folder(**{"series.csv": SERIES.replace("1", "x", 1)})),
     "series.csv"),
    ("scene missing", zipped(run_folder(**{"scene.json": None})), "scene.json is missing"),
    ("scene not JSON", zipped(run_folder(**{"scene.json": "{"})), "not valid JSON"),
    ("scene invalid", zipped(run_folder(**{"scene.json": json.dumps({"n": -1})})),
     "scene.json:"),
    ("summary a list", zipped(run_folder(**{"summary.json": "[]"})), "not an object"),
    ("snapshot not npz", zipped(run_folder(**{"snapshots/snapshot_0000.npz": b"junk"})),
     "snapshot_0000.npz"),
    ("snapshot arrays", zipped(run_folder(**{"snapshots/snapshot_0000.npz": npz(t=np.zeros(1))})),
     "arrays missing"),
]


@pytest.mark.parametrize("name,blob,says", BAD, ids=[b[0] for b in BAD])
def test_malformed_archive_gets_422(client, tmp_path, name, blob, says):
    r = client.post("/api/jobs/import", content=blob, headers={"Content-Type": "application/zip"})
    assert r.status_code == 422, (name, r.text)
    detail = r.json()["detail"]
    assert detail[0]["field"] == "(archive)" and says in detail[0]["msg"], detail
    assert client.get("/api/jobs").json()["count"] == 0
    assert not any((tmp_path / "data" / "jobs").iterdir())


def test_zipped_run_folder_with_its_folder_name_imports(client):
    blob = zipped({f"quick/{k}": v for k, v in run_folder().items()})
    r = client.post("/api/jobs/import", content=blob, headers={"Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["origin"] == "imported" and job["status"] == "completed"
    assert client.get(f"/api/jobs/{job['id']}/series").json()["series"]["N"] == [1]
    assert len(client.get(f"/api/jobs/{job['id']}/snapshots").json()) == 1


def test_the_same_file_imported_again_returns_its_job(client, tmp_path):
    """The same bytes imported twice give one job: the second answer is 200 with that job
    (and its Location), and no second folder is made. After that job is deleted, the file
    imports anew (201); a different file is another job."""
    blob = zipped(run_folder())
    hdr = {"Content-Type": "application/zip"}
    first = client.post("/api/jobs/import", content=blob, headers=hdr)
    assert first.status_code == 201, first.text
    again = client.post("/api/jobs/import", content=blob, headers=hdr)
    assert again.status_code == 200, again.text
    jid = first.json()["id"]
    assert again.json()["id"] == jid and again.headers["location"] == f"/api/jobs/{jid}"
    assert client.get("/api/jobs").json()["count"] == 1
    assert [p.name for p in (tmp_path / "data" / "jobs").iterdir()] == [jid]
    other = client.post("/api/jobs/import", content=zipped({f"quick/{k}": v for k, v in
                                                            run_folder().items()}),
                        headers=hdr)
    assert other.status_code == 201 and other.json()["id"] != jid
    assert client.delete(f"/api/jobs/{jid}").status_code in (200, 204)
    anew = client.post("/api/jobs/import", content=blob, headers=hdr)
    assert anew.status_code == 201 and anew.json()["id"] not in (jid, other.json()["id"])


def test_a_duplicate_found_only_inside_the_write_returns_the_first_job(tmp_path, monkeypatch):
    """Two uploads of one file at once: the check before parsing misses (the first is not
    written yet), the check inside the write finds it. The second then returns the first's
    job, leaves no folder of its own, and says clearly if that job was deleted meanwhile."""
    from foamlab.service import archive
    from foamlab.service.store import Store

    store = Store(tmp_path)
    try:
        blob = zipped(run_folder())
        first = archive.import_archive(store, blob, 10_000)
        monkeypatch.setattr(store, "imported_job", lambda digest: None)  # the race
        with pytest.raises(archive.AlreadyImported) as got:
            archive.import_archive(store, blob, 10_000)
        assert got.value.row["id"] == first["id"]
        assert [p.name for p in (tmp_path / "jobs").iterdir()] == [first["id"]]
        real_job = store.job
        monkeypatch.setattr(store, "job", lambda jid: None if jid == first["id"]
                            else real_job(jid))
        with pytest.raises(archive.ArchiveError, match="deleted meanwhile"):
            archive.import_archive(store, blob, 10_000)
        assert [p.name for p in (tmp_path / "jobs").iterdir()] == [first["id"]]
    finally:
        store.close()
