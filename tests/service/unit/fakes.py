"""A fake executor and an in-process app for the unit tests of the service."""

from __future__ import annotations

import threading

import httpx
import numpy as np
from fastapi.testclient import TestClient

from foamlab.engine.observables import SERIES_COLUMNS
from foamlab.service import Settings, create_app
from tests.support.lab import wait_for


def scripted_run(task, rows: int = 4, n: int = 30) -> list[tuple]:
    """The messages of a short scene run: ``rows`` series rows (N falling from ``n``), a
    snapshot after each, one G* spectrum, the summary."""
    rng = np.random.default_rng(7)
    out = []
    for k in range(rows):
        row = {c: float(k) / 10 for c in SERIES_COLUMNS}
        row["N"] = n - k
        out.append(("frame", "progress", {"progress": k / rows, "t": row["t"]}))
        out.append(("frame", "series", {"index": k, "row": row}))
        m = n - k
        out.append(("frame", "snapshot", {
            "index": k, "t": row["t"], "t_star": row["t_star"], "positions": rng.random((m, 2)),
            "radii": rng.random(m) + 0.5, "ids": np.arange(m, dtype=np.int64),
            "box": np.array([10.0, 10.0]), "tilt": 0.0,
            "radius_pdf": {"x": [0.5, 1.0], "p": [1.0, 1.0]}}))
    out.append(("frame", "gstar", {"index": 0, "t": 0.1, "t_star": 0.1, "omega": [0.1, 1.0],
                                   "g_prime": [1.0, 2.0], "g_double_prime": [0.5, 0.4]}))
    out.append(("frame", "done", {"ok": True, "stop_reason": "completed", "wall_s": 0.01,
                                  "snapshots": rows, "provenance": {"foamlab": "test"}}))
    out.append(("end", None))
    return out


class FakeExecutor:
    """An :class:`~foamlab.service.jobs.executor.Executor` in this process. A submitted task
    plays ``script(task)`` (default :func:`scripted_run`) to the sink on a thread; with
    ``hold=True`` it stays running until :meth:`release` (or a cancel) ends it."""

    name = "fake"

    def __init__(self, workers: int = 1, script=scripted_run, hold: bool = False):
        self.workers, self.script, self.hold = workers, script, hold
        self.tasks: list = []
        self.running: dict[str, threading.Event] = {}
        self._lock = threading.Lock()

    def start(self, sink, on_idle) -> None:
        self.sink, self.on_idle = sink, on_idle
        on_idle()

    def submit(self, task) -> bool:
        with self._lock:
            if len(self.running) >= self.workers:
                return False
            gate = self.running[task.job_id] = threading.Event()
            self.tasks.append(task)
        if not self.hold:
            gate.set()
        threading.Thread(target=self._play, args=(task, gate), daemon=True).start()
        return True

    def _play(self, task, gate: threading.Event) -> None:
        gate.wait()
        messages = [("end", "cancelled: stopped")] if getattr(gate, "cancelled", False) \
            else self.script(task)
        for msg in messages:
            self.sink(task.job_id, msg)
        with self._lock:
            self.running.pop(task.job_id, None)
        self.on_idle()

    def release(self, job_id: str) -> None:
        self.running[job_id].set()

    def cancel(self, job_id: str) -> None:
        gate = self.running.get(job_id)
        if gate is not None:
            gate.cancelled = True
            gate.set()

    def idle(self) -> int:
        return self.workers - len(self.running)

    def info(self) -> dict:
        return {"executor": self.name, "workers": self.workers, "ready": self.workers,
                "busy": len(self.running), "pids": []}

    def shutdown(self) -> None:
        for gate in list(self.running.values()):
            gate.set()


def settings_for(data_dir, **kw) -> Settings:
    return Settings(data_dir=data_dir, workers=1, warm_up=False, **kw)


def lab_client(settings: Settings, executor=None) -> TestClient:
    """A TestClient on a fresh app (use it as a context manager: that runs the lifespan)."""
    app = create_app(settings, executor=executor or FakeExecutor())
    return TestClient(app, base_url="http://localhost")


def wait_finished(client: TestClient, job_id: str, timeout: float = 10.0) -> dict:
    """Poll until the job has ended (the fake runs on a thread); returns the job."""
    return wait_for(lambda: (j := client.get(f"/api/jobs/{job_id}").json())["status"]
                    in ("completed", "failed", "cancelled") and j, timeout, "job end")


def httpx_transport(client: TestClient) -> httpx.BaseTransport:
    """An httpx transport that answers through the in-process ``client``, for
    :class:`foamlab.client.Client` (which uses httpx, where the TestClient may use httpx2:
    its own transport then does not fit an httpx client). Whole bodies only, no streams."""

    def handler(request: httpx.Request) -> httpx.Response:
        r = client.request(request.method, str(request.url.copy_with(scheme=None, host=None)),
                           content=request.read(), headers=dict(request.headers))
        return httpx.Response(r.status_code, headers=list(r.headers.multi_items()),
                              content=r.content)

    return httpx.MockTransport(handler)
