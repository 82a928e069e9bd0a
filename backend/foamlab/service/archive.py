"""Archives: one zip holding a job's run folder in the CLI's format (written by the same
:class:`foamlab.io.rundir.RunWriter`, so the two never drift apart), plus ``provenance.json``
and ``job.json``. :func:`import_archive` reads such a zip — or a zipped ``foamlab run``
folder — back into a finished job.

Importing treats the zip as untrusted: only the known member names are read; every member's
unpacked size is bounded before it is read (and the total, also against the upload's size),
including the arrays inside each snapshot ``.npz`` (itself a zip), whose shapes and types are
checked from their ``.npy`` headers before any array is loaded (``allow_pickle=False``); the
scene is validated and every member checked against it (dimension, lengths, finite values,
types); a member that fails names itself and the problem (:class:`ArchiveError`, HTTP 422);
snapshots are checked and stored one at a time, and a failed import leaves nothing behind. No
member name is ever used as a path.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import shutil
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.engine.simulation import Frame
from foamlab.io.rundir import RunWriter, dumps
from foamlab.scene import SceneError

from .store import Store
from .store.repo import insert_event, insert_job, insert_snapshot, new_job_id, snapshot_meta
from .validation import MAX_ERRORS, ScreenError, capped, checked_scene, error_list

MAX_MEMBERS = 200_000
MAX_SNAPSHOTS = 100_000
MAX_UNPACKED = 2 * 2**30  # all members read, unpacked (snapshot arrays included)
MAX_RATIO = 100  # ... and at most this many times the upload (but MIN_ALLOWANCE always)
MIN_ALLOWANCE = 64 * 2**20
MAX_JSON = {"scene.json": 64 * 2**20, "summary.json": 2**20, "provenance.json": 2**20,
            "gstar.json": 32 * 2**20, "radius_pdf.json": 32 * 2**20}
MAX_SERIES_BYTES = 64 * 2**20
MAX_SERIES_ROWS = 200_000
MAX_SPECTRA = 10_000
MAX_LIST = 100_000  # entries in one list of gstar.json / radius_pdf.json
SNAPSHOT_ARRAYS = {"positions", "radii", "ids", "box", "tilt", "t", "t_star"}


class ArchiveError(ValueError):
    """What is wrong with an archive: ``errors`` are messages that start with the member."""

    def __init__(self, errors: str | list[str], total: int | None = None):
        self.errors = [errors] if isinstance(errors, str) else list(errors)
        self.total = len(self.errors) if total is None else total
        super().__init__("; ".join(self.errors))

    def detail(self) -> list[dict]:
        """The 422 detail: ``{"field": "(archive)", "msg"}`` each, capped with a count."""
        return capped([{"field": "(archive)", "msg": m} for m in self.errors[:MAX_ERRORS]],
                      self.total)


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


DAMAGED = (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError,
           RuntimeError, ValueError)


class _Reader:
    """Reads members of the upload within the unpacked-size allowance."""

    def __init__(self, z: zipfile.ZipFile, upload_size: int):
        self.z = z
        self.left = min(MAX_UNPACKED, max(MIN_ALLOWANCE, MAX_RATIO * upload_size))
        self.allowance = self.left

    def charge(self, name: str, size: int) -> None:
        if size > self.left:
            raise ArchiveError(f"{name}: the archive unpacks to more than {self.allowance} "
                               f"bytes (at most {MAX_RATIO} times the upload, "
                               f"{MIN_ALLOWANCE} bytes at least, {MAX_UNPACKED} at most)")
        self.left -= size

    def read(self, name: str, info: zipfile.ZipInfo, cap: int) -> bytes:
        if info.file_size > cap:
            raise ArchiveError(f"{name}: unpacks to {info.file_size} bytes; the limit is {cap}")
        self.charge(name, info.file_size)
        try:
            with self.z.open(info) as f:
                data = f.read(cap + 1)
        except DAMAGED as exc:
            raise ArchiveError(f"{name}: damaged ({str(exc)[:120]})") from None
        if len(data) != info.file_size:
            raise ArchiveError(f"{name}: damaged (unpacks to another size than it says)")
        return data


def _members(z: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ArchiveError(f"(archive): more than {MAX_MEMBERS} members")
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


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (JSON has no NaN or infinity)")


def _json(rd: _Reader, names, name, default=None):
    if name not in names:
        if default is not None:
            return default
        raise ArchiveError(f"{name} is missing")
    data = rd.read(name, names[name], MAX_JSON[name])
    try:
        return json.loads(data, parse_constant=_reject_constant)
    except RecursionError:
        raise ArchiveError(f"{name}: not valid JSON (nested too deeply)") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"{name}: not valid JSON ({str(exc)[:160]})") from None


def _is_num(v, *, none: bool = False) -> bool:
    if v is None:
        return none
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        return float(text)


def _scene(rd: _Reader, names, max_n: int):
    data = _json(rd, names, "scene.json")
    try:
        return checked_scene(data, max_n)
    except (SceneError, ScreenError) as exc:
        first, total = error_list(exc)
        raise ArchiveError([f"scene.json: {e['field']}: {e['msg']}" for e in first],
                           total) from None


def _summary(rd: _Reader, names) -> dict:
    summary = _json(rd, names, "summary.json")
    if not isinstance(summary, dict):
        raise ArchiveError("summary.json: not an object")
    types = {"ok": (bool,), "stop_reason": (str,), "message": (str, type(None)),
             "provenance": (dict,)}
    for key, allowed in types.items():
        if key in summary and not isinstance(summary[key], allowed):
            want = " or ".join("null" if t is type(None) else
                               {"bool": "true/false", "str": "a string",
                                "dict": "an object"}[t.__name__] for t in allowed)
            raise ArchiveError(f"summary.json: {key} must be {want}")
    for key in ("stop_reason", "message"):
        if isinstance(summary.get(key), str) and len(summary[key]) > 10_000:
            raise ArchiveError(f"summary.json: {key} is longer than 10000 characters")
    return summary


def _records(rd: _Reader, names, name: str, need_lists: tuple[str, ...]) -> list[dict]:
    """gstar.json / radius_pdf.json: a list of objects with finite t, t_star and (for G*)
    number lists of one length."""
    items = _json(rd, names, name, default=[])
    if not isinstance(items, list):
        raise ArchiveError(f"{name}: not a list")
    if len(items) > MAX_SPECTRA:
        raise ArchiveError(f"{name}: more than {MAX_SPECTRA} entries")
    for k, item in enumerate(items):
        where = f"{name}: entry {k}"
        if not isinstance(item, dict):
            raise ArchiveError(f"{where}: not an object")
        for key in ("t", "t_star"):
            if not _is_num(item.get(key)):
                raise ArchiveError(f"{where}: {key} must be a finite number")
        lengths = set()
        for key in need_lists:
            v = item.get(key)
            if not isinstance(v, list) or len(v) > MAX_LIST:
                raise ArchiveError(f"{where}: {key} must be a list of at most {MAX_LIST} "
                                   "numbers")
            if not all(_is_num(x, none=True) for x in v):
                raise ArchiveError(f"{where}: {key} must hold numbers only")
            lengths.add(len(v))
        if len(lengths) > 1:
            raise ArchiveError(f"{where}: {', '.join(need_lists)} differ in length")
    return items


def _series(rd: _Reader, names) -> list[tuple]:
    name = "series.csv"
    info = names[name]
    if info.file_size > MAX_SERIES_BYTES:
        raise ArchiveError(f"{name}: unpacks to {info.file_size} bytes; the limit is "
                           f"{MAX_SERIES_BYTES}")
    rd.charge(name, info.file_size)
    rows = []
    try:
        with rd.z.open(info) as raw, io.TextIOWrapper(raw, encoding="utf-8",
                                                      newline="") as text:
            reader = csv.reader(text)
            header = next(reader, None)
            if header is None or set(SERIES_COLUMNS) - set(header):
                raise ArchiveError(f"{name}: missing columns "
                                   f"{sorted(set(SERIES_COLUMNS) - set(header or []))}")
            idx = [header.index(c) for c in SERIES_COLUMNS]
            for rec in reader:
                line = reader.line_num
                if line > MAX_SERIES_ROWS + 1:
                    raise ArchiveError(f"{name}: more than {MAX_SERIES_ROWS} lines")
                if not rec:
                    continue  # a blank line
                if len(rec) != len(header):
                    raise ArchiveError(f"{name}: line {line} has {len(rec)} values; the "
                                       f"header has {len(header)}")
                try:
                    rows.append(tuple(_number(rec[i]) for i in idx))
                except ValueError:
                    bad = next(c for c, i in zip(SERIES_COLUMNS, idx, strict=True)
                               if not _parses(rec[i]))
                    raise ArchiveError(f"{name}: line {line}: {bad} is not a number "
                                       f"({rec[header.index(bad)][:40]!r})") from None
    except ArchiveError:
        raise
    except UnicodeDecodeError:
        raise ArchiveError(f"{name}: not UTF-8 text") from None
    except csv.Error as exc:
        raise ArchiveError(f"{name}: not a CSV table ({str(exc)[:120]})") from None
    except DAMAGED as exc:
        raise ArchiveError(f"{name}: damaged ({str(exc)[:120]})") from None
    return rows


def _parses(text: str) -> bool:
    try:
        _number(text)
        return True
    except ValueError:
        return False


def _npy_header(f, name: str, key: str):
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(f, max_header_size=10_000)
        if version in ((2, 0), (3, 0)):
            return np.lib.format.read_array_header_2_0(f, max_header_size=10_000)
    except DAMAGED as exc:
        raise ArchiveError(f"{name}: {key}: not a .npy array ({str(exc)[:120]})") from None
    raise ArchiveError(f"{name}: {key}: unknown .npy version {version}")


def _snapshot(rd: _Reader, name: str, info: zipfile.ZipInfo, scene, max_n: int) -> dict:
    """The arrays of one snapshot ``.npz``, each checked (size, then shape and type from its
    header, then values) before the next is read."""
    dim = scene.dim
    cap = 8 * (dim + 2) * max_n + 2**20
    raw = rd.read(name, info, cap)
    try:
        inner = zipfile.ZipFile(io.BytesIO(raw))
    except DAMAGED:
        raise ArchiveError(f"{name}: not an .npz file") from None
    with inner:
        members = {i.filename: i for i in inner.infolist()}
        missing = sorted(k for k in SNAPSHOT_ARRAYS if f"{k}.npy" not in members)
        if missing:
            raise ArchiveError(f"{name}: arrays missing: {', '.join(missing)}")
        sizes = sum(members[f"{k}.npy"].file_size for k in SNAPSHOT_ARRAYS)
        if sizes > cap:
            raise ArchiveError(f"{name}: its arrays unpack to {sizes} bytes; the limit for "
                               f"n <= {max_n} in {dim}D is {cap}")
        rd.charge(name, sizes)
        heads = {}
        for key in sorted(SNAPSHOT_ARRAYS):
            try:
                with inner.open(members[f"{key}.npy"]) as f:
                    heads[key] = _npy_header(f, name, key)
            except DAMAGED as exc:
                raise ArchiveError(f"{name}: {key}: damaged ({str(exc)[:120]})") from None
        n = _check_heads(name, heads, dim, max_n)
        arrays = {}
        for key in sorted(SNAPSHOT_ARRAYS):
            try:
                with inner.open(members[f"{key}.npy"]) as f:
                    arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
            except DAMAGED as exc:
                raise ArchiveError(f"{name}: {key}: damaged ({str(exc)[:120]})") from None
    _check_values(name, arrays, n)
    return arrays


def _check_heads(name: str, heads: dict, dim: int, max_n: int) -> int:
    def fail(key, msg):
        raise ArchiveError(f"{name}: {key}: {msg}")

    for key, (shape, _fortran, dtype) in heads.items():
        if dtype.hasobject or dtype.kind not in ("iu" if key == "ids" else "fiu"):
            fail(key, f"has type {dtype}; {'integers' if key == 'ids' else 'numbers'} "
                      "are needed")
        if key in ("t", "t_star", "tilt") and shape not in ((), (1,)):
            fail(key, f"has shape {shape}; one number is needed")
    n_shape = heads["radii"][0]
    if len(n_shape) != 1:
        fail("radii", f"has shape {n_shape}; [n] is needed")
    n = n_shape[0]
    if n > max_n:
        fail("radii", f"has {n} entries; n: at most {max_n} (FOAMLAB_MAX_N)")
    pos = heads["positions"][0]
    if pos != (n, dim):
        fail("positions", f"has shape {list(pos)}; the scene is {dim}D with {n} radii, so "
                          f"[{n}, {dim}] is needed")
    if heads["ids"][0] != (n,):
        fail("ids", f"has shape {list(heads['ids'][0])}; [{n}] is needed")
    if heads["box"][0] != (dim,):
        fail("box", f"has shape {list(heads['box'][0])}; the scene is {dim}D")
    return n


def _check_values(name: str, a: dict, n: int) -> None:
    if not np.isfinite(a["positions"]).all():
        raise ArchiveError(f"{name}: positions: not all finite")
    if not (np.isfinite(a["radii"]).all() and (a["radii"] > 0).all()):
        raise ArchiveError(f"{name}: radii: each must be a finite number > 0")
    if not (np.isfinite(a["box"]).all() and (a["box"] > 0).all()):
        raise ArchiveError(f"{name}: box: each side must be a finite number > 0")
    for key in ("t", "t_star", "tilt"):
        if not np.isfinite(a[key]).all():
            raise ArchiveError(f"{name}: {key}: not finite")
    if len(np.unique(a["ids"])) != n:
        raise ArchiveError(f"{name}: ids: not distinct")
    for key in ("t", "t_star", "tilt"):
        a[key] = np.asarray(a[key]).reshape(())


class AlreadyImported(Exception):
    """The same file was imported before, as the job ``row`` (still stored)."""

    def __init__(self, row: dict):
        super().__init__(row["id"])
        self.row = row


def import_archive(store: Store, body: bytes, max_n: int) -> dict:
    """Store the archive (or zipped run folder) ``body`` as a finished job; returns its row.
    Raises :class:`ArchiveError` saying which member is wrong and how; nothing is stored
    then. The same bytes imported again (while that job is stored) raise
    :class:`AlreadyImported` with its row, and nothing new is stored."""
    digest = hashlib.sha256(body).hexdigest()
    row = store.imported_job(digest)
    if row is not None:
        raise AlreadyImported(row)
    try:
        z = zipfile.ZipFile(io.BytesIO(body))
    except (zipfile.BadZipFile, ValueError, OSError):
        raise ArchiveError("not a zip file") from None
    with z:
        rd = _Reader(z, len(body))
        names = _members(z)
        scene = _scene(rd, names, max_n)
        summary = _summary(rd, names)
        prov = _json(rd, names, "provenance.json", default={}) or summary.get("provenance", {})
        if not isinstance(prov, dict):
            raise ArchiveError("provenance.json: not an object")
        spectra = _records(rd, names, "gstar.json", ("omega", "g_prime", "g_double_prime"))
        pdfs = _records(rd, names, "radius_pdf.json", ())
        rows = _series(rd, names)
        snaps = sorted(n for n in names if n.startswith("snapshots/snapshot_")
                       and n.endswith(".npz"))
        if len(snaps) > MAX_SNAPSHOTS:
            raise ArchiveError(f"snapshots: more than {MAX_SNAPSHOTS}")
        jid = new_job_id()
        try:
            return _store_import(store, jid, scene, summary, prov, spectra, pdfs, rows,
                                 (lambda name=n: _snapshot(rd, name, names[name], scene,
                                                           max_n) for n in snaps), digest)
        except BaseException:
            shutil.rmtree(store.job_dir(jid), ignore_errors=True)
            raise


def _store_import(store: Store, jid: str, scene, summary, prov, spectra, pdfs, rows,
                  snaps, digest: str) -> dict:
    now = time.time()
    status = "completed" if summary.get("ok", False) else (
        "cancelled" if summary.get("stop_reason") == "cancelled" else "failed")
    snap_rows = []
    pdf_by_t = {(p.get("t"), p.get("t_star")): p for p in pdfs}
    for k, load in enumerate(snaps):
        a = load()  # checked; one snapshot in memory at a time
        rel = store.save_snapshot_arrays(jid, k, {**a, "index": np.asarray(k)})
        pdf = pdf_by_t.get((float(a["t"]), float(a["t_star"])))
        if pdf is not None:
            pdf = {k2: v for k2, v in pdf.items() if k2 not in ("t", "t_star")}
        snap_rows.append((snapshot_meta(k, a, scene.dim, pdf), rel))
        del a
    message = summary.get("message")

    def op(con):
        # the same file imported meanwhile by another request: that job stands, this one is
        # not written (its files are removed by the caller)
        got = con.execute("SELECT i.job_id FROM imports i JOIN jobs j ON j.id = i.job_id "
                          "WHERE i.sha256=?", (digest,)).fetchone()
        if got is not None:
            return got[0]
        con.execute("INSERT OR REPLACE INTO imports (sha256, job_id) VALUES (?, ?)",
                    (digest, jid))
        insert_job(con, jid, scene, status=status, origin="imported", created_at=now,
                   started_at=now, finished_at=now, progress=1.0 if status == "completed" else 0.0,
                   summary=dumps(summary), provenance=dumps(prov),
                   message=message if status == "completed" else None,
                   error=None if status == "completed" else message)
        insert_event(con, jid, "status", json.dumps({"status": "imported"}))
        for i, r in enumerate(rows):
            insert_event(con, jid, "series",
                         dumps({"index": i, "row": dict(zip(SERIES_COLUMNS, r, strict=True))}),
                         f"series:{i}")
        last = None
        for meta, rel in snap_rows:
            last = insert_snapshot(con, jid, meta, rel), meta["index"]
        if last is not None:
            insert_event(con, jid, "snapshot", last[0], f"snapshot:{last[1]}")
        for i, s in enumerate(spectra):
            s = dict(s)
            s.setdefault("index", i)
            insert_event(con, jid, "gstar", dumps(s), f"gstar:{i}")
        insert_event(con, jid, "status", json.dumps({"status": status}))
        insert_event(con, jid, "done", dumps({"status": status, **summary}), "done")
        return None

    other = store.call(op, jobs=[jid])
    if other is not None:
        row = store.job(other)
        if row is None:  # imported by another request and deleted since, both meanwhile
            raise ArchiveError("this file was imported and deleted meanwhile by other "
                               "requests; send it again")
        raise AlreadyImported(row)
    return store.job(jid)
