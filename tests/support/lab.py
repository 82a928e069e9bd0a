"""A real lab for tests: ``foamlab serve`` in a subprocess on a free 127.0.0.1 port."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from foamlab.scene.presets import get_preset

FOAMLAB = str(Path(sys.executable).with_name("foamlab"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def small_scene(n: int = 150, n_below: int = 60, seed: int = 1, **extra) -> dict:
    """The quick preset made small: a few seconds on one core."""
    s = get_preset("quick")
    s.update(n=n, seed=seed, name=f"small n={n}", **extra)
    s["stages"][2]["until"]["n_below"] = n_below
    return s


def long_scene(seed: int = 2) -> dict:
    """Runs for minutes: for cancellation and crash tests (always cancelled or killed)."""
    s = get_preset("quick")
    s.update(n=1500, seed=seed, name="long")
    s["stages"][2]["until"] = {"n_below": 5, "t_star": 10_000}
    return s


class LabServer:
    def __init__(self, data_dir: Path, *, workers: int = 2, env: dict | None = None,
                 token: str | None = None):
        self.data_dir = Path(data_dir)
        self.workers = workers
        self.env = {**os.environ, **(env or {})}
        self.env.pop("FOAMLAB_TOKEN", None)
        self.token = token
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log_path = self.data_dir.parent / f"{self.data_dir.name}-server.log"

    def start(self, timeout: float = 90.0) -> LabServer:
        cmd = [FOAMLAB, "serve", "--port", str(self.port), "--data", str(self.data_dir),
               "--workers", str(self.workers), "--log-level", "warning"]
        if self.token:
            cmd += ["--token", self.token]
        log = open(self.log_path, "ab")  # noqa: SIM115 - kept open while it runs
        self.proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited {self.proc.returncode}: {self.log()}")
            try:
                h = httpx.get(self.url + "/api/health", timeout=2).json()
                if h["ready"] == self.workers:
                    return self
            except (httpx.HTTPError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        raise TimeoutError(f"server did not start: {self.log()}")

    def log(self) -> str:
        try:
            return self.log_path.read_text()[-4000:]
        except OSError:
            return ""

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def client(self, **kw) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        return httpx.Client(base_url=self.url, timeout=30, headers=headers, **kw)


def parse_sse(lines):
    """(id, event, data-json) from SSE lines."""
    ev_id, name, data = None, None, []
    for line in lines:
        if line == "":
            if ev_id is not None:
                yield int(ev_id), name, json.loads("\n".join(data))
            ev_id, name, data = None, None, []
        elif line.startswith(":"):
            continue
        else:
            field, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if field == "id":
                ev_id = value
            elif field == "event":
                name = value
            elif field == "data":
                data.append(value)


def follow(http: httpx.Client, job_id: str, *, last_id: int | None = None,
           stop_after: int | None = None, timeout: float = 120.0) -> list[tuple]:
    """Read the job's event stream (to its end, or ``stop_after`` events)."""
    headers = {} if last_id is None else {"Last-Event-ID": str(last_id)}
    out = []
    t0 = time.monotonic()
    with http.stream("GET", f"/api/jobs/{job_id}/events", headers=headers,
                     timeout=httpx.Timeout(timeout)) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for ev in parse_sse(r.iter_lines()):
            out.append(ev)
            if stop_after is not None and len(out) >= stop_after:
                break
            assert time.monotonic() - t0 < timeout, "stream did not end in time"
    return out


def wait_done(http: httpx.Client, job_id: str, timeout: float = 120.0) -> dict:
    """Follow the job's events to its ``done`` event; returns the job."""
    events = follow(http, job_id, timeout=timeout)
    assert events and events[-1][1] == "done", events[-3:]
    return http.get(f"/api/jobs/{job_id}").json()


def cancel_within_two_seconds(http: httpx.Client, job_id: str) -> dict:
    """Cancel a running job and check it ends 'cancelled' within 2 s; returns the job."""
    t0 = time.monotonic()
    r = http.post(f"/api/jobs/{job_id}/cancel")
    assert r.status_code == 200 and r.json()["cancel_requested"] is True
    job = wait_done(http, job_id, timeout=10)
    elapsed = time.monotonic() - t0
    assert job["status"] == "cancelled", job
    assert elapsed < 2.0, elapsed
    return job


def first_event(http: httpx.Client, job_id: str, kind: str, timeout: float = 60.0) -> tuple:
    """Wait (on the stream) for the job's first event of ``kind``."""
    headers = {}
    t0 = time.monotonic()
    with http.stream("GET", f"/api/jobs/{job_id}/events", headers=headers,
                     timeout=httpx.Timeout(timeout)) as r:
        for ev in parse_sse(r.iter_lines()):
            if ev[1] == kind:
                return ev
            assert ev[1] != "done", f"job ended before a {kind} event"
            assert time.monotonic() - t0 < timeout
    raise AssertionError(f"no {kind} event")


def wait_for(pred, timeout: float = 60.0, what: str = "condition", interval: float = 0.05):
    """Poll ``pred()`` until truthy (bounded); for states without an event to await."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise TimeoutError(f"{what} not reached in {timeout} s")
