"""Thread slots of the lab: a job asks for ``resources.threads``; the executor never runs more
threads than its budget (the cores) in total, a job waits until its slots are free, a request
above the budget is a 422 naming the field and the limit, and /api/health tells the budget."""

from __future__ import annotations

import os
import threading

import pytest

from foamlab.service.jobs.executor import LocalProcessExecutor
from foamlab.service.jobs.worker import THREAD_ENV, Task, limit_threads, scene_threads
from tests.support.lab import small_scene, wait_for

from .fakes import FakeExecutor, lab_client, settings_for, wait_finished


class BudgetExecutor(FakeExecutor):
    """The fake executor with a thread budget, counting what its running tasks hold (the
    local executor's rule), recording the most threads ever held at once."""

    def __init__(self, workers: int, threads: int, hold: bool = True):
        super().__init__(workers=workers, hold=hold)
        self.threads = threads
        self.held: dict[str, int] = {}
        self.peak = 0
        self._tlock = threading.Lock()

    def free_threads(self) -> int:
        with self._tlock:
            return self.threads - sum(self.held.values())

    def submit(self, task) -> bool:
        with self._tlock:
            if sum(self.held.values()) + task.threads > self.threads:
                return False
            if not super().submit(task):
                return False
            self.held[task.job_id] = task.threads
            self.peak = max(self.peak, sum(self.held.values()))
        return True

    def _play(self, task, gate):
        super()._play(task, gate)

    def release(self, job_id: str) -> None:
        with self._tlock:
            self.held.pop(job_id, None)
        super().release(job_id)

    def info(self) -> dict:
        return {**super().info(), "threads_total": self.threads,
                "threads_busy": sum(self.held.values())}


def scene_with(threads: int) -> dict:
    s = small_scene()
    s["resources"] = {"threads": threads}
    return s


@pytest.fixture()
def budget(tmp_path):
    ex = BudgetExecutor(workers=3, threads=4)
    with lab_client(settings_for(tmp_path / "data"), ex) as c:
        yield c, ex


def test_request_above_the_budget_is_422_naming_field_and_limit(budget):
    client, ex = budget
    r = client.post("/api/jobs", json=scene_with(5))
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["field"] == "resources.threads" and "at most 4" in err["msg"]
    assert ex.tasks == []
    # the schema's own bound, for any lab
    r = client.post("/api/jobs", json=scene_with(0))
    assert r.status_code == 422 and "resources.threads" in r.text


def test_jobs_wait_for_free_thread_slots(budget):
    client, ex = budget
    a = client.post("/api/jobs", json=scene_with(3)).json()["id"]
    b = client.post("/api/jobs", json=scene_with(2)).json()["id"]
    c = client.post("/api/jobs", json=scene_with(1)).json()["id"]
    wait_for(lambda: client.get(f"/api/jobs/{a}").json()["status"] == "running", 10, "a runs")
    # 3 + 2 > 4: b waits (a free worker is not enough), and c, behind it, too
    h = client.get("/api/health").json()
    assert h["threads_total"] == 4 and h["threads_busy"] == 3
    assert client.get(f"/api/jobs/{b}").json()["status"] == "queued"
    assert client.get(f"/api/jobs/{c}").json()["status"] == "queued"
    assert [t.job_id for t in ex.tasks] == [a] and ex.tasks[0].threads == 3
    ex.release(a)
    wait_finished(client, a)
    wait_for(lambda: client.get(f"/api/jobs/{c}").json()["status"] != "queued", 10, "b, c run")
    assert {t.job_id: t.threads for t in ex.tasks} == {a: 3, b: 2, c: 1}
    assert ex.peak <= 4
    ex.release(b)
    ex.release(c)
    for j in (b, c):
        assert wait_finished(client, j)["status"] == "completed"
    assert client.get("/api/health").json()["threads_busy"] == 0


def test_local_executor_counts_thread_slots(monkeypatch):
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    ex = LocalProcessExecutor(3, warm=False, threads=4)
    # the workers it would spawn may use the whole budget
    assert os.environ["NUMBA_NUM_THREADS"] == "4"
    for s in ex.slots:
        s.ready = True
    assert ex.submit(Task("a", {}, threads=3))
    assert ex.free_threads() == 1
    assert not ex.submit(Task("b", {}, threads=2))  # a worker is free, the threads are not
    assert ex.submit(Task("c", {}, threads=1))
    info = ex.info()
    assert info["threads_total"] == 4 and info["threads_busy"] == 4
    ex.slots[0].tasks.get_nowait()  # (no worker thread here takes it)
    ex.slots[0].job_id = None  # a ended
    assert ex.submit(Task("b", {}, threads=2))
    assert ex.info()["threads_busy"] == 3


def test_worker_thread_helpers(monkeypatch):
    import os

    import numba

    from foamlab.engine.rheology.blas import openblas_thread_controls

    assert scene_threads({"resources": {"threads": 2}}) == 2
    assert scene_threads({"n": 3}) == 1
    for k in THREAD_ENV:  # restored after the test (the calls below set them)
        monkeypatch.setenv(k, os.environ.get(k, "1"))
    prev = numba.get_num_threads()
    blas = openblas_thread_controls()
    prev_blas = [get() for get, _ in blas]
    try:
        assert limit_threads(1)["numba"] == 1 and numba.get_num_threads() == 1
        top = numba.config.NUMBA_NUM_THREADS
        out = limit_threads(10**6)
        assert out["numba"] == top  # within NUMBA_NUM_THREADS
        assert numba.get_num_threads() == top  # raised again after a one-thread job
        # BLAS threads and the variables no more than the cores: OpenBLAS would start 64
        cores = os.cpu_count()
        assert out["blas"] == cores and [get() for get, _ in blas] == [cores] * len(blas)
        assert all(os.environ[k] == str(cores) for k in THREAD_ENV if k != "NUMBA_NUM_THREADS")
    finally:
        numba.set_num_threads(prev)
        for (_, put), n in zip(blas, prev_blas, strict=True):
            put(n)


def test_fake_executor_without_budget_is_unbounded(tmp_path):
    with lab_client(settings_for(tmp_path / "data"), FakeExecutor()) as client:
        r = client.post("/api/jobs", json=scene_with(64))
        assert r.status_code == 201
        assert wait_finished(client, r.json()["id"])["status"] == "completed"
        assert client.get("/api/health").json()["threads_total"] is None
