"""Scaling of the lab on the Dask executor: an 8-job sweep-like batch (8 seeds of one small
fixed scene) on a ``distributed.LocalCluster`` of 1 and of 2 worker processes (1 thread
each), each through a real lab (``foamlab serve --executor dask``).

    python -m benchmarks.bench_dask_scaling [--jobs 8] [--n 300] [--rounds 1]

Per cluster size: a warm-up job per worker first (numba's cache), then the batch's wall
time from the first submit to the last job's end; efficiency = T(1) / (2 T(2)). Rounds
alternate 1 and 2 workers so a loaded machine affects both alike.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from foamlab.scene.presets import get_preset
from foamlab.service.launcher import LabProcess


def scene(n: int, seed: int) -> dict:
    s = get_preset("quick")
    s.update(n=n, seed=seed, name=f"scaling seed={seed}")
    s["stages"][2]["until"]["n_below"] = n // 3
    return s


def wait_all(http, ids, timeout=900.0) -> list[dict]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        jobs = [http.get(f"/api/jobs/{j}").json() for j in ids]
        if all(j["status"] in ("completed", "failed", "cancelled") for j in jobs):
            return jobs
        time.sleep(0.1)
    raise TimeoutError("batch did not finish")


def batch(workers: int, jobs: int, n: int, tmp: Path) -> dict:
    import distributed

    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address=None)
    lab = LabProcess(tmp / f"data-{workers}-{time.time_ns()}", workers=workers,
                     args=["--executor", "dask", "--scheduler", cluster.scheduler_address],
                     log_path=None)
    try:
        lab.start()
        with lab.client() as http:
            warm = [http.post("/api/jobs", json=scene(60, 100 + i)).json()["id"]
                    for i in range(workers)]
            wait_all(http, warm)
            t0 = time.perf_counter()
            ids = [http.post("/api/jobs", json=scene(n, s)).json()["id"] for s in range(jobs)]
            done = wait_all(http, ids)
            wall = time.perf_counter() - t0
            used = len({j["worker"] for j in done})
            ok = sum(j["status"] == "completed" for j in done)
    finally:
        lab.stop()
        cluster.close()
    return {"bench": "dask_scaling", "workers": workers, "jobs": jobs, "n": n,
            "completed": ok, "workers_used": used, "wall_s": wall}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_dask_scaling")
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.jobs, a.n = 4, 150
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.rounds):
            for w in (1, 2):
                rows.append(batch(w, a.jobs, a.n, Path(d)))
                print(rows[-1], flush=True)
    t1 = min(r["wall_s"] for r in rows if r["workers"] == 1)
    t2 = min(r["wall_s"] for r in rows if r["workers"] == 2)
    rows.append({"bench": "dask_scaling_summary", "t1_s": t1, "t2_s": t2, "speedup": t1 / t2,
                 "efficiency": t1 / (2 * t2)})
    print(rows[-1], flush=True)
    return rows


if __name__ == "__main__":
    main()
