"""Archives: one zip holding a job's run folder in the CLI's format (written by the same
:class:`foamlab.io.rundir.RunWriter`, so the two never drift apart), plus ``provenance.json``
and ``job.json``. :func:`import_archive` reads such a zip — or a zipped ``foamlab run``
folder — back into a finished job.

Importing treats the zip as untrusted: only the known member names are read, sizes are
bounded, ``.npz`` files load with ``allow_pickle=False``, the scene is validated, and no
member name is ever used as a path.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.engine.simulation import Frame
from foamlab.io.rundir import RunWriter, dumps
from foamlab.scene import SceneError, load_scene

from .store import Store
from .store.repo import insert_event, insert_job, insert_snapshot, new_job_id, snapshot_meta

MAX_MEMBERS = 200_000
MAX_UNPACKED = 4 * 2**30


class ArchiveError(ValueError):
    pass


def write_run_folder(store: Store, job: dict, out: Path) -> None:
    """Replay a stored job into ``out`` through the CLI's RunWriter."""
    jid = job["id"]
    w = RunWriter(out, json.loads(job["scene"]))
    for d in store.indexed(jid, "series"):
        row = {c: (math.nan if v is None else v) for c, v in d["row"].items()}
        w.add(Frame("series", {"index": d["index"], "row": row}))
    for s in store.snapshots(jid):
        meta, arrays = store.snapshot_arrays(jid, s["k"])
        data = dict(arrays)
        if "radius_pdf" in meta:
            data["radius_pdf"] = meta["radius_pdf"]
        w.add(Frame("snapshot", data))
    for d in store.indexed(jid, "gstar"):
        w.add(Frame("gstar", d))
    if job["summary"]:
        summary = json.loads(job["summary"])
    else:
        summary = {"ok": False, "stop_reason": job["status"],
                   "message": f"archived while {job['status']}"}
    if job["provenance"] and "provenance" not in summary:
        summary["provenance"] = json.loads(job["provenance"])
    w.finish(summary)


def build_archive(store: Store, job: dict) -> tuple[Path, tempfile.TemporaryDirectory]:
    """The zip of ``job`` in a temporary folder (the caller removes it)."""
    from .schemas import JobPublic

    tmp = tempfile.TemporaryDirectory(prefix="foamlab-archive-")
    root = Path(tmp.name)
    run = root / "run"
    write_run_folder(store, job, run)
    (run / "provenance.json").write_text(job["provenance"] or "{}")
    (run / "job.json").write_text(JobPublic.from_row(job).model_dump_json(indent=2))
    path = root / f"{job['id']}.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(run.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(run).as_posix())
    return path, tmp


# -- import ------------------------------------------------------------------------------------
def looks_like_zip(body: bytes) -> bool:
    """True when ``body``'s zip directory can be read (no member is unpacked)."""
    try:
        with zipfile.ZipFile(io.BytesIO(body)):
            return True
    except (zipfile.BadZipFile, ValueError, OSError):
        return False


def _members(z: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ArchiveError("too many members")
    if sum(i.file_size for i in infos) > MAX_UNPACKED:
        raise ArchiveError("unpacks to more than 4 GiB")
    names = {}
    # accept a run folder zipped with its top-level folder name ("quick/series.csv")
    prefixes = {i.filename.rsplit("/", 1)[0] + "/" if i.filename.endswith("series.csv")
                and "/" in i.filename else "" for i in infos
                if i.filename.endswith("series.csv")}
    if len(prefixes) != 1:
        raise ArchiveError("no single series.csv in the archive")
    prefix = prefixes.pop()
    for i in infos:
        if i.filename.startswith(prefix) and not i.is_dir():
            names[i.filename[len(prefix):]] = i
    return names


def _json(z, names, name, default=None):
    if name not in names:
        if default is not None:
            return default
        raise ArchiveError(f"{name} is missing")
    try:
        return json.loads(z.read(names[name]))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"{name}: not valid JSON ({exc})") from None


def _number(text: str):
    try:
        v = int(text)
    except ValueError:
        v = float(text)
    return v


def import_archive(store: Store, body: bytes, max_n: int) -> dict:
    """Store the archive (or zipped run folder) ``body`` as a finished job; returns its row.
    Raises :class:`ArchiveError` saying what is wrong with it."""
    try:
        z = zipfile.ZipFile(io.BytesIO(body))
    except (zipfile.BadZipFile, ValueError):
        raise ArchiveError("not a zip file") from None
    with z:
        names = _members(z)
        try:
            scene = load_scene(_json(z, names, "scene.json"), max_n=max_n)
        except SceneError as exc:
            raise ArchiveError(f"scene.json: {exc}") from None
        summary = _json(z, names, "summary.json")
        if not isinstance(summary, dict):
            raise ArchiveError("summary.json: not an object")
        prov = _json(z, names, "provenance.json", default={}) or summary.get("provenance", {})
        spectra = _json(z, names, "gstar.json", default=[])
        pdfs = _json(z, names, "radius_pdf.json", default=[])
        try:
            text = z.read(names["series.csv"]).decode()
            reader = csv.DictReader(io.StringIO(text))
            if reader.fieldnames is None or set(SERIES_COLUMNS) - set(reader.fieldnames):
                raise ArchiveError("series.csv: missing columns")
            rows = [{c: _number(r[c]) for c in SERIES_COLUMNS} for r in reader]
        except (UnicodeDecodeError, ValueError, KeyError) as exc:
            raise ArchiveError(f"series.csv: {exc}") from None
        snaps = []
        for name in sorted(n for n in names if n.startswith("snapshots/snapshot_")
                           and n.endswith(".npz")):
            try:
                with np.load(io.BytesIO(z.read(names[name])), allow_pickle=False) as f:
                    arrays = {k: f[k] for k in f.files}
                snaps.append(arrays)
            except (ValueError, OSError, zipfile.BadZipFile) as exc:
                raise ArchiveError(f"{name}: {exc}") from None
    for k, a in enumerate(snaps):
        if not {"positions", "radii", "ids", "box", "tilt", "t", "t_star"} <= set(a):
            raise ArchiveError(f"snapshot {k}: arrays missing")
    return _store_import(store, scene, summary, prov, spectra, pdfs, rows, snaps)


def _store_import(store: Store, scene, summary, prov, spectra, pdfs, rows, snaps) -> dict:
    jid = new_job_id()
    now = time.time()
    status = "completed" if summary.get("ok", False) else (
        "cancelled" if summary.get("stop_reason") == "cancelled" else "failed")
    snap_rows = []
    pdf_by_t = {(p.get("t"), p.get("t_star")): p for p in pdfs if isinstance(p, dict)}
    for k, a in enumerate(snaps):
        rel = store.save_snapshot_arrays(jid, k, {**a, "index": np.asarray(k)})
        pdf = pdf_by_t.get((float(a["t"]), float(a["t_star"])))
        if pdf is not None:
            pdf = {k2: v for k2, v in pdf.items() if k2 not in ("t", "t_star")}
        snap_rows.append((snapshot_meta(k, a, scene.dim, pdf), rel))
    message = summary.get("message")

    def op(con):
        insert_job(con, jid, scene, status=status, origin="imported", created_at=now,
                   started_at=now, finished_at=now, progress=1.0 if status == "completed" else 0.0,
                   summary=dumps(summary), provenance=dumps(prov),
                   message=message if status == "completed" else None,
                   error=None if status == "completed" else message)
        insert_event(con, jid, "status", json.dumps({"status": "imported"}))
        for i, r in enumerate(rows):
            insert_event(con, jid, "series", dumps({"index": i, "row": r}), f"series:{i}")
        last = None
        for meta, rel in snap_rows:
            last = insert_snapshot(con, jid, meta, rel), meta["index"]
        if last is not None:
            insert_event(con, jid, "snapshot", last[0], f"snapshot:{last[1]}")
        for i, s in enumerate(spectra if isinstance(spectra, list) else []):
            s = dict(s)
            s.setdefault("index", i)
            insert_event(con, jid, "gstar", dumps(s), f"gstar:{i}")
        insert_event(con, jid, "status", json.dumps({"status": status}))
        insert_event(con, jid, "done", dumps({"status": status, **summary}), "done")

    store.call(op, jobs=[jid])
    return store.job(jid)
