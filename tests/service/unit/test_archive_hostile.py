"""Hostile and malformed archives, each built here: bombs (a snapshot .npz whose arrays
unpack to far more than the upload, a series.csv of newlines, .npy headers that lie) and
archives that do not fit their scene get 422 naming the member and the problem, quickly and
without unpacking them, and leave no job, row or file behind."""

from __future__ import annotations

import io
import json
import resource
import time
import zipfile

import numpy as np
import pytest

from foamlab.engine.observables import SERIES_COLUMNS
from tests.support.lab import small_scene

from .fakes import lab_client, settings_for

SERIES = ",".join(SERIES_COLUMNS) + "\r\n" + ",".join("1" for _ in SERIES_COLUMNS) + "\r\n"
SUMMARY = {"ok": True, "stop_reason": "completed"}
ZIP = {"Content-Type": "application/zip"}


def snap(n: int = 2, dim: int = 2, **changes) -> dict:
    a = dict(positions=np.full((n, dim), 0.5), radii=np.ones(n), ids=np.arange(n),
             box=np.ones(dim), tilt=np.asarray(0.0), t=np.asarray(0.0), t_star=np.asarray(0.0))
    a.update(changes)
    return {k: v for k, v in a.items() if v is not None}


def npz(compressed: bool = True, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def zipped(members: dict, method=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def run_folder(scene=None, **changes) -> dict:
    members = {"scene.json": json.dumps(scene or small_scene()), "series.csv": SERIES,
               "summary.json": json.dumps(SUMMARY),
               "snapshots/snapshot_0000.npz": npz(**snap())}
    members.update({k.replace("__", "/"): v for k, v in changes.items()})
    return {k: v for k, v in members.items() if v is not None}


def lying_npy(shape: tuple, dtype: str = "<f8", data: bytes = b"\0" * 16) -> bytes:
    """A .npy whose header claims ``shape`` over a few bytes of data."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


def npz_with(**raw_members) -> bytes:
    """An .npz of the good snapshot with some ``.npy`` members replaced by raw bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for key, arr in snap().items():
            if key not in raw_members:
                b = io.BytesIO()
                np.lib.format.write_array(b, np.asanyarray(arr))
                z.writestr(f"{key}.npy", b.getvalue())
        for key, data in raw_members.items():
            z.writestr(f"{key}.npy", data)
    return buf.getvalue()


def bad_checksum() -> bytes:
    blob = zipped(run_folder(), zipfile.ZIP_STORED)
    assert blob.count(b'"completed"') == 1
    return blob.replace(b'"completed"', b'"completex"')


def csv_bomb() -> bytes:  # 16 MiB of newlines: ~16 kB compressed
    return zipped(run_folder(**{"series.csv": SERIES + "\r\n" * (8 * 2**20)}))


def npz_bomb() -> bytes:  # positions of 64 MiB of zeros: ~64 kB; stored in the outer zip
    big = snap(positions=np.zeros((2**22, 2)))
    return zipped(run_folder(**{"snapshots__snapshot_0000.npz": npz(**big)}), zipfile.ZIP_STORED)


def scene3d() -> dict:
    s = small_scene()
    s["dim"] = 3
    return s


def bad_positions_scene(n: int = 5000) -> dict:
    s = small_scene()
    del s["n"]
    s["initial"] = {"box": [1.0, 1.0], "positions": [["x", 0]] * n, "radii": [0.01] * n}
    return s


S = "snapshots__snapshot_0000.npz"
SNAP = "snapshots/snapshot_0000.npz"
HOSTILE = [
    ("npz bomb", npz_bomb, f"{SNAP}: its arrays unpack to"),
    ("csv bomb", csv_bomb, "series.csv: more than 200000 lines"),
    ("lying npy shape", lambda: zipped(run_folder(**{S: npz_with(
        positions=lying_npy((2**26, 2)), radii=lying_npy((2**26,)))})),
     f"{SNAP}: radii: has 67108864 entries"),
    ("lying npy size", lambda: zipped(run_folder(**{S: npz_with(positions=lying_npy((2, 2)))})),
     f"{SNAP}: positions: damaged"),
    ("pickled npy", lambda: zipped(run_folder(**{S: npz_with(ids=lying_npy((2,), "|O"))})),
     f"{SNAP}: ids"),
    ("bad checksum", bad_checksum, "summary.json: damaged"),
    ("short csv row", lambda: zipped(run_folder(**{"series.csv": SERIES + "1,2\r\n"})),
     "series.csv: line 3 has 2 values"),
    ("csv text", lambda: zipped(run_folder(**{"series.csv": SERIES + SERIES.split("\r\n")[1]
                                                .replace("1", "x", 1) + "\r\n"})),
     "series.csv: line 3: t is not a number"),
    ("summary ok a string", lambda: zipped(run_folder(**{"summary.json": '{"ok": "yes"}'})),
     "summary.json: ok must be true/false"),
    ("summary message a number", lambda: zipped(run_folder(**{
        "summary.json": '{"ok": false, "message": 5}'})), "summary.json: message must be"),
    ("summary provenance a list", lambda: zipped(run_folder(**{
        "summary.json": '{"ok": true, "provenance": []}'})), "summary.json: provenance"),
    ("summary NaN", lambda: zipped(run_folder(**{"summary.json": '{"ok": true, "x": NaN}'})),
     "summary.json: not valid JSON"),
    ("provenance a list", lambda: zipped(run_folder(**{"provenance.json": "[1]"})),
     "provenance.json: not an object"),
    ("gstar not objects", lambda: zipped(run_folder(**{"gstar.json": "[1, 2]"})),
     "gstar.json: entry 0: not an object"),
    ("gstar lengths", lambda: zipped(run_folder(**{"gstar.json": json.dumps([{
        "t": 0, "t_star": 0, "omega": [1, 2], "g_prime": [1], "g_double_prime": [1, 2]}])})),
     "gstar.json: entry 0: omega, g_prime, g_double_prime differ in length"),
    ("radius pdf t missing", lambda: zipped(run_folder(**{"radius_pdf.json": '[{"x": [1]}]'})),
     "radius_pdf.json: entry 0: t must be"),
    ("3D scene, 2D snapshot", lambda: zipped(run_folder(scene3d())),
     f"{SNAP}: positions: has shape [2, 2]; the scene is 3D"),
    ("positions/radii lengths", lambda: zipped(run_folder(**{S: npz(**snap(
        positions=np.zeros((3, 2))))})), f"{SNAP}: positions: has shape [3, 2]"),
    ("NaN positions", lambda: zipped(run_folder(**{S: npz(**snap(
        positions=np.array([[0.5, np.nan], [0.1, 0.2]])))})), f"{SNAP}: positions: not all"),
    ("negative radius", lambda: zipped(run_folder(**{S: npz(**snap(
        radii=np.array([1.0, -1.0])))})), f"{SNAP}: radii"),
    ("float ids", lambda: zipped(run_folder(**{S: npz(**snap(ids=np.zeros(2)))})),
     f"{SNAP}: ids: has type float64"),
    ("t an array", lambda: zipped(run_folder(**{S: npz(**snap(t=np.zeros(3)))})),
     f"{SNAP}: t: has shape (3,)"),
    ("second snapshot bad", lambda: zipped(run_folder(**{
        "snapshots__snapshot_0001.npz": npz(**snap(box=np.array([1.0, np.inf])))})),
     "snapshots/snapshot_0001.npz: box"),
    ("member not npz", lambda: zipped(run_folder(**{S: b"junk"})), f"{SNAP}: not an .npz"),
    ("array missing", lambda: zipped(run_folder(**{S: npz(**snap(tilt=None))})),
     f"{SNAP}: arrays missing: tilt"),
]


@pytest.mark.parametrize("name,build,says", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_archive_gets_422_and_leaves_nothing(client, tmp_path, name, build, says):
    blob = build()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.monotonic()
    r = client.post("/api/jobs/import", content=blob, headers=ZIP)
    elapsed = time.monotonic() - t0
    assert r.status_code == 422, (name, r.text[:300])
    detail = r.json()["detail"]
    assert detail[0]["field"] == "(archive)" and says in detail[0]["msg"], detail
    assert client.get("/api/jobs").json()["count"] == 0
    jobs = tmp_path / "data" / "jobs"
    assert not jobs.exists() or not any(jobs.iterdir()), list(jobs.rglob("*"))
    assert elapsed < 5.0, elapsed
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert grown_mb < 48, grown_mb  # the npz bomb alone would be 64 MiB unpacked


def test_scene_errors_in_an_archive_are_capped(client):
    r = client.post("/api/jobs/import", content=zipped(run_folder(bad_positions_scene())),
                    headers=ZIP)
    assert r.status_code == 422 and len(r.content) < 16_000
    detail = r.json()["detail"]
    assert detail[0]["msg"].startswith("scene.json: initial.positions[0]")
    assert detail[-1] == {"field": "(more)", "msg": "4950 more errors not listed (5000 in all)"}


def test_unpacked_total_is_bounded_by_the_upload(client, monkeypatch):
    from foamlab.service import archive

    monkeypatch.setattr(archive, "MIN_ALLOWANCE", 1000)
    monkeypatch.setattr(archive, "MAX_RATIO", 2)
    padded = run_folder(**{"provenance.json": json.dumps({"pad": " " * 200_000})})
    r = client.post("/api/jobs/import", content=zipped(padded), headers=ZIP)
    assert r.status_code == 422 and "provenance.json: the archive unpacks to more than" in \
        r.json()["detail"][0]["msg"]


def test_a_3d_archive_with_3d_snapshots_imports(tmp_path):
    members = run_folder(scene3d(), **{S: npz(**snap(dim=3))})
    with lab_client(settings_for(tmp_path / "data")) as client:
        r = client.post("/api/jobs/import", content=zipped(members), headers=ZIP)
        assert r.status_code == 201, r.text
        jid = r.json()["id"]
        s = client.get(f"/api/jobs/{jid}/snapshots/0").json()
        assert s["dim"] == 3 and np.shape(s["positions"]) == (2, 3)
