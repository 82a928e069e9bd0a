"""Throughput on 1 and 2 (or more) threads, interleaved, each in a fresh process.

``python benchmarks/bench_threads.py [--sizes 1000,10000,100000] [--threads 1,2] [--rounds 2]
[--dims 2,3] [--pc2]``: particle-steps per second (wall and process CPU), pair builds, peak RSS
per bubble; the best of the rounds and the spread. Results are bit-identical for every thread
count (tests/hard/test_threads.py), so only the time differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

CODE = """
import json, resource, sys, time
sys.path.insert(0, {here!r})
from bench_engine import _sim
dim, n, steps, pc2 = {dim}, {n}, {steps}, {pc2}
integ = {{"method": "pc2", "tol": 1e-6}} if pc2 else None
eff = ("elastic", "gas_film") if pc2 else ("elastic",)
sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72, eff, integ, epsilon=1e-9)
for _ in range(20):
    sim.integrator.step(dyn, sim.state)
b0 = sim.pairs.n_builds
t, c = time.perf_counter(), time.process_time()
for _ in range(steps):
    sim.integrator.step(dyn, sim.state)
w, cp = time.perf_counter() - t, time.process_time() - c
print(json.dumps({{"wall_ps": n * steps / w, "cpu_ps": n * steps / cp, "wall_s": w,
                  "builds": sim.pairs.n_builds - b0,
                  "rss_bytes_per_bubble": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                  * 1024 / n}}))
"""


def one(dim, n, threads, pc2):
    steps = max(20, min(2000, 3_000_000 // n))
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", CODE.format(here=HERE, dim=dim, n=n,
                                                             steps=steps, pc2=pc2)],
                         env=env, capture_output=True, text=True, timeout=1800, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--pc2", action="store_true", help="pc2 elastic + gas_film (else euler)")
    a = ap.parse_args(argv)
    threads = [int(t) for t in a.threads.split(",")]
    for dim in (int(d) for d in a.dims.split(",")):
        for n in (int(s) for s in a.sizes.split(",")):
            res = {t: [] for t in threads}
            for r in range(a.rounds):
                for t in (threads if r % 2 == 0 else threads[::-1]):  # interleaved
                    res[t].append(one(dim, n, t, a.pc2))
            row = {"dim": dim, "n": n, "method": "pc2+gas_film" if a.pc2 else "euler"}
            for t in threads:
                ws = [x["wall_ps"] for x in res[t]]
                row[f"t{t}_wall_ps_best"] = max(ws)
                row[f"t{t}_wall_ps_spread"] = max(ws) / min(ws)
                row[f"t{t}_cpu_ps_best"] = max(x["cpu_ps"] for x in res[t])
                row[f"t{t}_rss_B_per_bubble"] = min(x["rss_bytes_per_bubble"] for x in res[t])
            if len(threads) > 1:
                row["speedup_best"] = row[f"t{threads[-1]}_wall_ps_best"] / \
                    row[f"t{threads[0]}_wall_ps_best"]
            print(json.dumps({k: (float(f"{v:.4g}") if isinstance(v, float) else v)
                              for k, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
