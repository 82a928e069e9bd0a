"""A Python client for the lab (``foamlab serve``), over httpx.

    from foamlab.client import Client
    from foamlab.scene.presets import get_preset

    with Client("http://127.0.0.1:8000") as lab:
        job = lab.submit(get_preset("quick"))            # or lab.submit(preset="quick")
        for ev in lab.events(job["id"]):                  # live; resumes after a drop
            if ev.event == "series":
                print(ev.data["row"]["t_star"], ev.data["row"]["N"])
        s = lab.series(job["id"])                         # column -> numpy array
        spectra = lab.gstar(job["id"])                    # list of dicts, numpy arrays
        snap = lab.snapshot(job["id"], -1)                # positions [n, dim], radii, ids
        lab.archive(job["id"], "quick.zip")               # the run folder as one file

        sweep = lab.submit_sweep(get_preset("quick"), {"phi": [0.86, 0.9], "seed": [1, 2]})
        lab.wait(sweep)                                   # a sweep: until all its jobs end
        rows = lab.sweep_table(sweep["id"])               # grid values + summary numbers

``events`` reconnects by itself with ``Last-Event-ID`` when the connection drops (also
across a server restart), so the events it yields have no gaps and no repeats.
This module needs only httpx and numpy; it does not import the service.
"""

from __future__ import annotations

import base64
import io
import json
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NamedTuple

import httpx
import numpy as np

SERIES_INT_COLUMNS = ("N",)
TERMINAL = ("completed", "failed", "cancelled")


class LabError(RuntimeError):
    """An error answer of the lab: ``status`` (HTTP code) and ``detail`` (its JSON)."""

    def __init__(self, status: int, detail):
        self.status, self.detail = status, detail
        super().__init__(f"HTTP {status}: {detail}")


class Event(NamedTuple):
    """One Server-Sent Event: ``id`` (increasing), ``event`` (status, progress, series,
    snapshot, gstar, accuracy, done) and ``data`` (parsed JSON); also the tuple
    ``(id, event, data)``."""

    id: int
    event: str
    data: dict

    def snapshot(self) -> dict:
        """A snapshot event's arrays (float32 positions [n, dim], radii, int32 ids)."""
        return decode_snapshot(self.data)


def decode_snapshot(data: dict | str) -> dict:
    """Decode the compact snapshot form of the event stream (base64 little-endian float32
    positions [n, dim] and radii, int32 ids); other keys are returned as they are."""
    d = json.loads(data) if isinstance(data, str) else dict(data)
    if d.get("encoding") != "base64":
        return d
    shape = [int(s) for s in d["shape"]]
    d["positions"] = np.frombuffer(base64.b64decode(d["positions"]), "<f4").reshape(shape)
    d["radii"] = np.frombuffer(base64.b64decode(d["radii"]), "<f4")
    d["ids"] = np.frombuffer(base64.b64decode(d["ids"]), "<i4")
    return d


class Client:
    """The lab's HTTP API as Python calls. ``token``: the bearer token of a lab bound to a
    non-loopback address (``foamlab serve --host 0.0.0.0`` prints where it is)."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, token: str | None = None,
                 timeout: float = 30.0, transport: httpx.BaseTransport | None = None):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url.rstrip("/"), headers=headers,
                                 timeout=timeout, transport=transport)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    # -- plumbing ---------------------------------------------------------------------------
    def _call(self, method: str, url: str, **kw) -> httpx.Response:
        r = self.http.request(method, url, **kw)
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise LabError(r.status_code, detail)
        return r

    def _json(self, method: str, url: str, **kw):
        return self._call(method, url, **kw).json()

    # -- jobs -------------------------------------------------------------------------------
    def health(self) -> dict:
        return self._json("GET", "/api/health")

    def presets(self) -> dict:
        return self._json("GET", "/api/presets")["presets"]

    def submit(self, scene: dict | str | None = None, *, preset: str | None = None) -> dict:
        """Queue a scene (dict or JSON text) or a named preset; returns the job."""
        if (scene is None) == (preset is None):
            raise ValueError("give a scene or a preset name")
        if preset is not None:
            return self._json("POST", "/api/jobs", params={"preset": preset})
        body = scene if isinstance(scene, str) else json.dumps(scene, allow_nan=False)
        return self._json("POST", "/api/jobs", content=body,
                          headers={"Content-Type": "application/json"})

    def job(self, job_id: str) -> dict:
        return self._json("GET", f"/api/jobs/{job_id}")

    def jobs(self, status: str | None = None, limit: int = 100) -> list[dict]:
        params = {"limit": limit, **({"status": status} if status else {})}
        return self._json("GET", "/api/jobs", params=params)["jobs"]

    def cancel(self, job_id: str) -> dict:
        return self._json("POST", f"/api/jobs/{job_id}/cancel")

    def delete(self, job_id: str) -> None:
        """Remove a finished job (its events and files); 409 while it is queued or running."""
        self._call("DELETE", f"/api/jobs/{job_id}")

    def submit_accuracy(self, scene: dict, *, tols=None, dts=None, ref_tol: float | None = None,
                        epsilons=None) -> dict:
        """Queue an accuracy study of ``scene`` (a job of kind 'accuracy'); unset options take
        the lab's defaults (those of ``foamlab accuracy``)."""
        body = {"scene": scene}
        for key, v in (("tols", tols), ("dts", dts), ("ref_tol", ref_tol),
                       ("epsilons", epsilons)):
            if v is not None:
                body[key] = [float(x) for x in v] if key != "ref_tol" else float(v)
        return self._json("POST", "/api/accuracy", content=json.dumps(body, allow_nan=False),
                          headers={"Content-Type": "application/json"})

    def accuracy(self, job_id: str) -> list[dict]:
        """An accuracy study's rows (the columns of accuracy.csv; NaN errors as NaN)."""
        rows = self._json("GET", f"/api/jobs/{job_id}/accuracy")["rows"]
        return [{k: (np.nan if v is None and (k.startswith("err") or k == "dt_star_removal")
                     else v) for k, v in r.items()} for r in rows]

    def events(self, job_id: str, *, last_event_id: int | None = None,
               reconnect: bool = True, retry_for: float = 60.0,
               max_stalls: int = 5) -> Iterator[Event]:
        """Follow the job's events to its end (``done``). After a dropped connection it
        reconnects with the last id seen, for up to ``retry_for`` seconds of failures; a
        stream that breaks ``max_stalls`` times in a row at the same event (no new event in
        between) raises :class:`LabError` instead of trying forever."""
        last = last_event_id
        failing_since = None
        stalls = 0
        while True:
            headers = {"Accept": "text/event-stream"}
            if last is not None:
                headers["Last-Event-ID"] = str(last)
            connected, got = False, 0
            why = "the lab ended the stream before the job's 'done' event"
            try:
                with self.http.stream("GET", f"/api/jobs/{job_id}/events", headers=headers,
                                      timeout=httpx.Timeout(30.0, read=60.0)) as r:
                    if r.status_code >= 400:
                        r.read()
                        raise LabError(r.status_code, r.text)
                    connected, failing_since = True, None
                    for ev in parse_sse(r.iter_lines()):
                        last = ev.id
                        got += 1
                        yield ev
                        if ev.event == "done":
                            return
                # the server ended the stream without 'done' (it is shutting down): retry
            except (httpx.TransportError, httpx.RemoteProtocolError) as exc:
                if not reconnect:
                    raise
                why = f"{type(exc).__name__}: {exc}"
            if not reconnect:
                return
            if got:
                stalls = 0
            elif connected:  # the lab answered but the stream broke before a new event
                stalls += 1
                if stalls >= max_stalls:
                    raise LabError(502, f"the event stream of job {job_id} broke {stalls} "
                                        f"times in a row after event {last} ({why}); "
                                        "giving up")
            now = time.monotonic()
            failing_since = failing_since or now
            if now - failing_since > retry_for:
                raise LabError(503, f"lost the event stream of {job_id} for {retry_for} s")
            time.sleep(min(4.0, 0.5 * 2 ** max(0, stalls - 1)))

    def wait(self, job_id: str | dict, timeout: float | None = None) -> dict:
        """Block until the job has ended; returns the job. Raises TimeoutError. Given a sweep
        (the dict :meth:`submit_sweep` or :meth:`sweep` returns), waits for the sweep
        (:meth:`wait_sweep`)."""
        if isinstance(job_id, dict):
            if "jobs" in job_id and "points" in job_id:
                return self.wait_sweep(job_id["id"], timeout)
            job_id = job_id["id"]
        t0 = time.monotonic()
        while True:
            job = self.job(job_id)
            if job["status"] in TERMINAL:
                return job
            if timeout is not None and time.monotonic() - t0 > timeout:
                raise TimeoutError(f"job {job_id} still {job['status']} after {timeout} s")
            try:
                for ev in self.events(job_id, reconnect=False):
                    if ev.event == "done":
                        break
                    if timeout is not None and time.monotonic() - t0 > timeout:
                        break
            except httpx.TransportError:
                time.sleep(0.5)

    # -- sweeps -----------------------------------------------------------------------------
    def submit_sweep(self, base: dict, grid: dict) -> dict:
        """Queue a sweep: one run job per point of ``grid`` (field -> list of values, dotted
        paths such as ``physics.epsilon``, ``{"zip": {...}}`` for lists that go together) on
        the scene ``base``. Returns the sweep, its ``jobs`` listing each point's job id and
        grid values. A bad field: :class:`LabError` 422 naming it."""
        body = json.dumps({"base": base, "grid": grid}, allow_nan=False)
        return self._json("POST", "/api/sweeps", content=body,
                          headers={"Content-Type": "application/json"})

    def sweep(self, sweep_id: str) -> dict:
        """A sweep: aggregate ``status``, ``progress``, ``counts`` and its ``jobs``."""
        return self._json("GET", f"/api/sweeps/{sweep_id}")

    def sweeps(self, limit: int = 100) -> list[dict]:
        return self._json("GET", "/api/sweeps", params={"limit": limit})["sweeps"]

    def cancel_sweep(self, sweep_id: str) -> dict:
        """Cancel the sweep's queued and running jobs."""
        return self._json("POST", f"/api/sweeps/{sweep_id}/cancel")

    def delete_sweep(self, sweep_id: str) -> None:
        """Remove an ended sweep with all its jobs; 409 while one is queued or running."""
        self._call("DELETE", f"/api/sweeps/{sweep_id}")

    def sweep_table(self, sweep_id: str) -> list[dict]:
        """The sweep's rows (the columns of sweep.csv; missing numbers as NaN)."""
        d = self._json("GET", f"/api/sweeps/{sweep_id}/table")
        num = set(d["columns"][d["columns"].index("run") + 2:])
        return [{k: (np.nan if v is None and k in num else v) for k, v in r.items()}
                for r in d["points"]]

    def sweep_events(self, sweep_id: str, *, last_event_id: int | None = None
                     ) -> Iterator[Event]:
        """Follow the sweep's stream (``point_status``, ``point_progress``, ``point_done``,
        then ``done``) to its end; one connection (see :meth:`wait_sweep` for a wait that
        survives dropped connections)."""
        headers = {"Accept": "text/event-stream"}
        if last_event_id is not None:
            headers["Last-Event-ID"] = str(last_event_id)
        with self.http.stream("GET", f"/api/sweeps/{sweep_id}/events", headers=headers,
                              timeout=httpx.Timeout(30.0, read=60.0)) as r:
            if r.status_code >= 400:
                r.read()
                raise LabError(r.status_code, r.text)
            for ev in parse_sse(r.iter_lines()):
                yield ev
                if ev.event == "done":
                    return

    def wait_sweep(self, sweep_id: str, timeout: float | None = None) -> dict:
        """Block until every job of the sweep has ended; returns the sweep. Follows the
        sweep's stream and resumes it (``Last-Event-ID``) after a dropped connection.
        Raises TimeoutError."""
        t0 = time.monotonic()
        last = None
        while True:
            sw = self.sweep(sweep_id)
            if sw["status"] in TERMINAL:
                return sw
            if timeout is not None and time.monotonic() - t0 > timeout:
                raise TimeoutError(f"sweep {sweep_id} still {sw['status']} after {timeout} s")
            try:
                for ev in self.sweep_events(sweep_id, last_event_id=last):
                    last = ev.id
                    if ev.event == "done" or (
                            timeout is not None and time.monotonic() - t0 > timeout):
                        break
            except httpx.TransportError:
                time.sleep(0.5)

    # -- results ----------------------------------------------------------------------------
    def series(self, job_id: str) -> dict[str, np.ndarray]:
        """Series columns (the names of docs/model.md) as numpy arrays (float64; N as int64)."""
        d = self._json("GET", f"/api/jobs/{job_id}/series")
        out = {}
        for c in d["columns"]:
            vals = [np.nan if v is None else v for v in d["series"][c]]
            out[c] = np.array(vals, dtype=np.int64 if c in SERIES_INT_COLUMNS else np.float64)
        return out

    def snapshots(self, job_id: str) -> list[dict]:
        return self._json("GET", f"/api/jobs/{job_id}/snapshots")

    def snapshot(self, job_id: str, k: int = -1) -> dict[str, np.ndarray]:
        """Snapshot ``k`` with full float64 arrays; negative ``k`` counts from the end
        (``-1``: the latest so far), as ``GET /api/jobs/{id}/snapshots/{k}`` does."""
        r = self._call("GET", f"/api/jobs/{job_id}/snapshots/{k}", params={"format": "npz"})
        with np.load(io.BytesIO(r.content), allow_pickle=False) as z:
            return {key: z[key] for key in z.files}

    def gstar(self, job_id: str) -> list[dict]:
        """G*(omega) spectra (docs/model.md §4 records); list values become numpy arrays, the
        rest is as recorded: ``converged``, ``max_force``, ``min_eigenvalue``, ``stable``,
        ``fire_steps``, ``newton_steps``, ``pushes``, ``unjammed``, ``shear_stable`` and
        ``reason`` say whether a spectrum can be trusted (``tau_r`` is None when not)."""
        out = []
        for s in self._json("GET", f"/api/jobs/{job_id}/gstar"):
            out.append({k: np.array(v, dtype=float) if isinstance(v, list) else v
                        for k, v in s.items()})
        return out

    def analysis(self, job_id: str) -> dict:
        """The analysis of a finished run job (docs/analysis.md: α with its window, τc, z
        against z_c, the radius PDF's collapse, τr); :class:`LabError` 409 while it runs."""
        return self._json("GET", f"/api/jobs/{job_id}/analysis")

    def sweep_analysis(self, sweep_id: str) -> dict:
        """The analysis of a finished sweep: per group (φ) the seeds combined, and the fits
        across groups (φc, β, the τr collapse exponent); :class:`LabError` 409 until every
        point has ended."""
        return self._json("GET", f"/api/sweeps/{sweep_id}/analysis")

    def archive(self, job_id: str, path: str | Path) -> Path:
        """Save the job's archive (zip of its run folder) to ``path``."""
        path = Path(path)
        with self.http.stream("GET", f"/api/jobs/{job_id}/archive") as r:
            if r.status_code >= 400:
                r.read()
                raise LabError(r.status_code, r.text)
            with open(path, "wb") as f:
                for chunk in r.iter_bytes():
                    f.write(chunk)
        return path

    def import_archive(self, path: str | Path) -> dict:
        """Reopen an archive (or a zipped ``foamlab run`` folder) as a finished job. The same
        file imported again, while that job is stored, returns that job (no second copy)."""
        return self._json("POST", "/api/jobs/import", content=Path(path).read_bytes(),
                          headers={"Content-Type": "application/zip"})


def parse_sse(lines: Iterable[str]) -> Iterator[Event]:
    """The events in the lines of a ``text/event-stream`` (the lab's: every event has an id
    and JSON data; comments such as the keep-alive pings are skipped)."""
    ev_id, ev_name, data = None, "message", []
    for line in lines:
        if line == "":
            if data and ev_id is not None:
                yield Event(int(ev_id), ev_name, json.loads("\n".join(data)))
            ev_id, ev_name, data = None, "message", []
            continue
        if line.startswith(":"):
            continue
        field, _, value = line.partition(":")
        value = value[1:] if value.startswith(" ") else value
        if field == "id":
            ev_id = value
        elif field == "event":
            ev_name = value
        elif field == "data":
            data.append(value)
