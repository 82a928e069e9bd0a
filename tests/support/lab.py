"""Helpers for tests against a real lab: the subprocess launcher
(:class:`foamlab.service.launcher.LabProcess`), small scenes, and event-stream followers built
on the client's SSE parser (events are :class:`foamlab.client.Event`, i.e. ``(id, event,
data)`` tuples)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import httpx

from foamlab.client import Event, parse_sse
from foamlab.scene.presets import get_preset
from foamlab.service.launcher import LabProcess

LabServer = LabProcess

__all__ = ["LabServer", "cancel_within_two_seconds", "first_event", "follow", "long_scene",
           "parse_sse", "small_scene", "stream", "wait_done", "wait_for"]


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


def stream(http: httpx.Client, job_id: str, *, last_id: int | None = None,
           timeout: float = 120.0) -> Iterator[Event]:
    """The job's events as they come (to the end of the stream), within ``timeout`` s."""
    headers = {} if last_id is None else {"Last-Event-ID": str(last_id)}
    t0 = time.monotonic()
    with http.stream("GET", f"/api/jobs/{job_id}/events", headers=headers,
                     timeout=httpx.Timeout(timeout)) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for ev in parse_sse(r.iter_lines()):
            yield ev
            assert time.monotonic() - t0 < timeout, "stream did not end in time"


def follow(http: httpx.Client, job_id: str, *, last_id: int | None = None,
           stop_after: int | None = None, timeout: float = 120.0) -> list[Event]:
    """Read the job's event stream (to its end, or ``stop_after`` events)."""
    out = []
    for ev in stream(http, job_id, last_id=last_id, timeout=timeout):
        out.append(ev)
        if stop_after is not None and len(out) >= stop_after:
            break
    return out


def first_event(http: httpx.Client, job_id: str, kind: str, timeout: float = 60.0,
                where: Callable[[dict], bool] | None = None) -> Event:
    """Wait (on the stream) for the job's first event of ``kind`` (whose data passes
    ``where``, when given)."""
    for ev in stream(http, job_id, timeout=timeout):
        if ev.event == kind and (where is None or where(ev.data)):
            return ev
        assert ev.event != "done", f"job ended before a {kind} event"
    raise AssertionError(f"no {kind} event")


def wait_done(http: httpx.Client, job_id: str, timeout: float = 120.0) -> dict:
    """Follow the job's events to its ``done`` event; returns the job."""
    events = follow(http, job_id, timeout=timeout)
    assert events and events[-1].event == "done", events[-3:]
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


def wait_for(pred, timeout: float = 60.0, what: str = "condition", interval: float = 0.05):
    """Poll ``pred()`` until truthy (bounded); for states without an event to await."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise TimeoutError(f"{what} not reached in {timeout} s")
