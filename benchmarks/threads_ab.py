"""One run, each step on one thread or on two at random: the two-thread speed-up measured
with the host's drift cancelled.

``python benchmarks/threads_ab.py [--sizes 100000] [--steps 300] [--cases 2e,2p,3e,3p]``

The threads-against-one tables of ``bench_threads.py`` time one run on one thread and then
another on two. On a shared host whose speed drifts by up to 1.5x within minutes, such a
ratio measures the drift as much as the code. The thread count changes no result (the
kernels give the same bits on any count: tests/hard/test_threads.py), so the steps of ONE
run can be shared between the two counts at random, each step timed alone: both counts then
see the same foam, the same pair lists and the same moments of the host. Printed per case:
the steps on each count, their mean and median ms, the speed-up of the means and of the
medians, and the same for the steps that followed a step on the same count. A step that
builds the pair list is timed with the others; the builds fall to both counts at random,
and the count of each is printed. A two-thread step right after a one-thread step can pay
for the host rescheduling the idle second virtual CPU; the steps after one on the same
count leave that out.

Cases: ``2e`` 2D euler elastic (φ = 0.9), ``2p`` 2D pc2 elastic + gas_film (tol 1e-6),
``3e``/``3p`` the same in 3D (φ = 0.72); the engine benchmark's random foams, 20 steps on two
threads first. The load average is printed with every row.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))

import numpy as np  # noqa: E402

CASES = {"2e": (2, False), "2p": (2, True), "3e": (3, False), "3p": (3, True)}


def interleaved(sim, dyn, counts, steps, seed=11):
    """Steps of one run, each on a thread count drawn at random from ``counts``; returns
    ({count: [ms of each step]}, {count: steps that built the pair list},
    {count: [ms of each step that followed a step on the same count]})."""
    from foamlab.engine.parallel import use_threads

    times = {k: [] for k in counts}
    same = {k: [] for k in counts}
    builds = {k: 0 for k in counts}
    prev = None
    rng = np.random.default_rng(seed)
    for k in counts * 2:  # every count's kernels loaded and its threads started
        with use_threads(k):
            for _ in range(3):
                sim.integrator.step(dyn, sim.state)
    for _ in range(steps):
        k = counts[int(rng.integers(len(counts)))]
        with use_threads(k):
            b0 = sim.pairs.n_builds
            t = time.perf_counter()
            sim.integrator.step(dyn, sim.state)
            dt = time.perf_counter() - t
        times[k].append(1e3 * dt)
        if k == prev:
            same[k].append(1e3 * dt)
        prev = k
        builds[k] += sim.pairs.n_builds != b0
    return times, builds, same


def case(name: str, n: int, steps: int) -> dict:
    from bench_engine import _sim

    from foamlab.engine.parallel import use_threads

    dim, pc2 = CASES[name]
    sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72,
                    ("elastic", "gas_film") if pc2 else ("elastic",),
                    {"method": "pc2", "tol": 1e-6} if pc2 else None)
    with use_threads(2):
        for _ in range(20):
            sim.integrator.step(dyn, sim.state)
    times, builds, same = interleaved(sim, dyn, [1, 2], steps)
    a, b = (np.asarray(times[k]) for k in (1, 2))
    sa, sb = (np.asarray(same[k]) for k in (1, 2))
    return {"case": name, "n": n, "mean": (a.mean(), b.mean()),
            "median": (float(np.median(a)), float(np.median(b))),
            "same": (float(np.median(sa)), float(np.median(sb)), sa.size, sb.size),
            "steps": (a.size, b.size), "builds": (builds[1], builds[2])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="100000")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--cases", default="2e,2p,3e,3p")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            ap.error(f"--cases: unknown case {c!r}; choose from {', '.join(CASES)}")
    print("| case | N | steps (1 / 2 thr) | builds (1 / 2) | ms a step, 1 thr: mean / median "
          "| 2 thr: mean / median | speed-up: means / medians | after a step on the same "
          "count: medians 1 / 2 thr (steps), speed-up | load |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in (int(s) for s in args.sizes.split(",")):
        for c in cases:
            r = case(c, n, args.steps)
            (m1, m2), (d1, d2) = r["mean"], r["median"]
            print(f"| {c} | {n} | {r['steps'][0]} / {r['steps'][1]} | {r['builds'][0]} / "
                  f"{r['builds'][1]} | {m1:.2f} / {d1:.2f} | {m2:.2f} / {d2:.2f} | "
                  f"{m1 / m2:.2f} / {d1 / d2:.2f} | {r['same'][0]:.2f} / {r['same'][1]:.2f} "
                  f"({r['same'][2]} / {r['same'][3]}), {r['same'][0] / r['same'][1]:.2f} | "
                  f"{os.getloadavg()[0]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
