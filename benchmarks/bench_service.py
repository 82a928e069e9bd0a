"""Service figures (docs/benchmarks.md, section "Service").

1. Overhead: the same scene through ``foamlab run`` (CLI processes) and through the lab
   (``foamlab serve``, warm workers), ``c`` copies at once for c = 1 and c = workers.
   Throughput ratio = CLI wall / service wall for the batch (>= 0.95 is the target), the
   median over ``--repeat`` alternating CLI/service pairs;
   the engine-only ratio compares the runs' own ``wall_s`` (summary.json), which leaves out
   process start and numba cache loading (the service pays those once, at start).
2. Latency: p50/p99 of ``GET /api/jobs/{id}`` while every worker runs a job and 20 clients
   follow the event streams (the followers run in another process, so their parsing does not
   slow the prober).

    .venv/bin/python benchmarks/bench_service.py [--n 1000] [--workers W] [--samples 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import httpx

from foamlab.scene.presets import get_preset
from foamlab.service.launcher import FOAMLAB, LabProcess


def bench_scene(n: int, seed: int = 1) -> dict:
    s = get_preset("quick")
    s.update(n=n, seed=seed, name=f"bench n={n}")
    s["stages"][2]["until"]["n_below"] = max(n // 5, 20)
    s["probes"] = {}  # the service's overhead, not G*'s cost, is measured here
    return s


def long_scene(seed: int) -> dict:
    s = get_preset("quick")
    s.update(n=3000, seed=seed, name="busy")
    s["stages"][2]["until"] = {"n_below": 5, "t_star": 10_000}
    return s


def run_cli(scenes: list[dict], tmp: Path) -> tuple[float, list[float]]:
    tmp.mkdir(parents=True, exist_ok=True)
    files = []
    for k, s in enumerate(scenes):
        f = tmp / f"scene{k}.json"
        f.write_text(json.dumps(s))
        files.append(f)
    t0 = time.perf_counter()
    procs = [subprocess.Popen([FOAMLAB, "run", str(f), "--out", str(tmp / f"out{k}"),
                               "--quiet"]) for k, f in enumerate(files)]
    for p in procs:
        if p.wait() != 0:
            raise RuntimeError("foamlab run failed")
    wall = time.perf_counter() - t0
    engine = [json.loads((tmp / f"out{k}" / "summary.json").read_text())["wall_s"]
              for k in range(len(files))]
    return wall, engine


def run_service(lab: LabProcess, scenes: list[dict]) -> tuple[float, list[float]]:
    with httpx.Client(base_url=lab.url, timeout=60) as http:
        t0 = time.perf_counter()
        ids = [http.post("/api/jobs", json=s).json()["id"] for s in scenes]
        jobs = []
        for jid in ids:
            with http.stream("GET", f"/api/jobs/{jid}/events",
                             timeout=httpx.Timeout(3600)) as r:
                for line in r.iter_lines():
                    if line.startswith("event: done"):
                        break
            jobs.append(http.get(f"/api/jobs/{jid}").json())
        wall = time.perf_counter() - t0
    for j in jobs:
        if j["status"] != "completed":
            raise RuntimeError(f"service job {j['status']}: {j['error']}")
    return wall, [j["summary"]["wall_s"] for j in jobs]


def _followers(url: str, jids: list[str], n: int, ready, stop) -> None:
    async def one(client, jid, counts, k):
        async with client.stream("GET", f"/api/jobs/{jid}/events") as r:
            async for line in r.aiter_lines():
                if line.startswith("id:"):
                    counts[k] += 1
                if stop.is_set():
                    return

    async def main():
        counts = [0] * n
        limits = httpx.Limits(max_connections=n + 4)
        async with httpx.AsyncClient(base_url=url, timeout=None, limits=limits) as c:
            tasks = [asyncio.create_task(one(c, jids[k % len(jids)], counts, k))
                     for k in range(n)]
            while min(counts) == 0:
                await asyncio.sleep(0.05)
            ready.set()
            while not stop.is_set():
                await asyncio.sleep(0.1)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())


def latency(lab: LabProcess, workers: int, samples: int, streams: int = 20) -> dict:
    with httpx.Client(base_url=lab.url, timeout=60) as http:
        jids = [http.post("/api/jobs", json=long_scene(100 + k)).json()["id"]
                for k in range(workers)]
        t0 = time.monotonic()
        while http.get("/api/health").json()["busy"] < workers:
            if time.monotonic() - t0 > 60:
                raise TimeoutError("workers did not all start")
            time.sleep(0.1)
        ctx = mp.get_context("spawn")
        ready, stop = ctx.Event(), ctx.Event()
        p = ctx.Process(target=_followers, args=(lab.url, jids, streams, ready, stop))
        p.start()
        if not ready.wait(60):
            raise TimeoutError("followers did not connect")
        lat = []
        for k in range(samples):
            t = time.perf_counter()
            r = http.get(f"/api/jobs/{jids[k % workers]}")
            lat.append(time.perf_counter() - t)
            assert r.status_code == 200
            time.sleep(0.005)
        busy = http.get("/api/health").json()["busy"]
        stop.set()
        p.join(30)
        for jid in jids:
            http.post(f"/api/jobs/{jid}/cancel")
    lat.sort()
    return {"samples": samples, "streams": streams, "workers_busy": busy,
            "p50_ms": 1e3 * statistics.median(lat),
            "p99_ms": 1e3 * lat[int(0.99 * (len(lat) - 1))], "max_ms": 1e3 * lat[-1]}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="bubbles in the overhead scene")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3, help="CLI/service pairs per batch size")
    ap.add_argument("--skip-overhead", action="store_true")
    args = ap.parse_args(argv)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        lab = LabProcess(tmp / "data", workers=args.workers, log_path=None).start(timeout=120)
        try:
            if not args.skip_overhead:
                for c in sorted({1, args.workers}):
                    # CLI and service alternate, so drifting machine load hits both alike
                    pairs = []
                    for rep in range(args.repeat):
                        scenes = [bench_scene(args.n, seed=1 + k) for k in range(c)]
                        cli = run_cli(scenes, tmp / f"cli{c}-{rep}")
                        svc = run_service(lab, scenes)
                        pairs.append((cli, svc))
                        print(f"  x{c} rep {rep}: CLI {cli[0]:.2f} s, service {svc[0]:.2f} s",
                              flush=True)
                    tr = statistics.median(cl[0] / sv[0] for cl, sv in pairs)
                    er = statistics.median(sum(cl[1]) / sum(sv[1]) for cl, sv in pairs)
                    row = {"bench": "overhead", "n": args.n, "jobs_at_once": c,
                           "repeats": args.repeat,
                           "cli_wall_s": [cl[0] for cl, _ in pairs],
                           "service_wall_s": [sv[0] for _, sv in pairs],
                           "throughput_ratio": tr, "engine_ratio": er}
                    rows.append(row)
                    print(f"overhead n={args.n} x{c}: median throughput ratio CLI/service "
                          f"{tr:.3f} (engine-only {er:.3f}) over {args.repeat} pairs",
                          flush=True)
            lat = latency(lab, args.workers, args.samples)
            rows.append({"bench": "latency", **lat})
            print(f"GET /api/jobs/{{id}} with {lat['streams']} streams, {lat['workers_busy']} "
                  f"workers busy: p50 {lat['p50_ms']:.1f} ms, p99 {lat['p99_ms']:.1f} ms, "
                  f"max {lat['max_ms']:.1f} ms ({lat['samples']} samples)", flush=True)
        finally:
            lab.stop(timeout=30)
    return rows


if __name__ == "__main__":
    main()
