"""A lab in a subprocess: ``foamlab serve`` on a free loopback port, started and stopped from
Python (the live tests, the browser tests and the service benchmark use it).

    lab = LabProcess(tmp / "data", workers=2, env={"FOAMLAB_MAX_N": "20000"}).start()
    try:
        job = lab.api("POST", "/api/jobs", params={"preset": "quick"}).json()
    finally:
        lab.stop()

:meth:`LabProcess.start` returns once every worker is warm (``/api/health`` says ``ready``);
:meth:`~LabProcess.kill` is SIGKILL (no shutdown code runs), for crash tests.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

FOAMLAB = str(Path(sys.executable).with_name("foamlab"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LabProcess:
    """``foamlab serve`` on ``data_dir`` with ``workers`` workers. ``env``: extra ``FOAMLAB_*``
    settings (an inherited ``FOAMLAB_TOKEN`` is dropped; ``token`` sets one); ``args``: more
flags of ``foamlab serve`` (``--executor dask --scheduler tcp://…``). ``log_path``:
    where its output goes (default: ``<data_dir>-server.log`` beside the data folder;
    None for no log)."""

    def __init__(self, data_dir: Path, *, workers: int = 2, env: dict | None = None,
                 token: str | None = None, log_path: Path | None | str = "default",
                 args: list[str] | tuple[str, ...] = ()):
        self.data_dir = Path(data_dir)
        self.workers = workers  # with --executor dask: the cluster's slots (threads)
        self.args = list(args)  # more flags of foamlab serve (--executor dask --scheduler …)
        self.env = {**os.environ, **(env or {})}
        self.env.pop("FOAMLAB_TOKEN", None)
        self.token = token
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        if log_path == "default":
            log_path = self.data_dir.parent / f"{self.data_dir.name}-server.log"
        self.log_path = None if log_path is None else Path(log_path)

    def start(self, timeout: float = 90.0) -> LabProcess:
        """Start it (again, after :meth:`kill` or :meth:`stop`) and wait until it is ready."""
        cmd = [FOAMLAB, "serve", "--port", str(self.port), "--data", str(self.data_dir),
               "--workers", str(self.workers), "--log-level", "warning", *self.args]
        if self.token:
            cmd += ["--token", self.token]
        if self.log_path is None:
            out = subprocess.DEVNULL
        else:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            out = open(self.log_path, "ab")  # noqa: SIM115 - the child keeps its own copy
        try:
            self.proc = subprocess.Popen(cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT)
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"foamlab serve exited {self.proc.returncode}: {self.log()}")
            try:
                if httpx.get(self.url + "/api/health", timeout=2).json()["ready"] == self.workers:
                    return self
            except (httpx.HTTPError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        self.stop()
        raise TimeoutError(f"foamlab serve did not become ready in {timeout} s: {self.log()}")

    def log(self) -> str:
        """The end of its output (for error messages)."""
        try:
            return self.log_path.read_text()[-4000:] if self.log_path else ""
        except OSError:
            return ""

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout: float = 20.0) -> None:
        """SIGTERM (a graceful shutdown), SIGKILL if it has not ended after ``timeout`` s."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def client(self, **kw) -> httpx.Client:
        """An httpx client on its URL (with the bearer token, if it has one)."""
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        return httpx.Client(base_url=self.url, timeout=30, headers=headers, **kw)

    def api(self, method: str, path: str, **kw) -> httpx.Response:
        """One request (a fresh connection each time)."""
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        return httpx.request(method, self.url + path, timeout=30,
                             headers={**headers, **kw.pop("headers", {})}, **kw)
