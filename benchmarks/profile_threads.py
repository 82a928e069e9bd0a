"""Per-kernel time of a step on 1 and 2 threads, each in a fresh process.

``python benchmarks/profile_threads.py [--n 100000] [--steps 60] [--threads 1,2]`` runs, for
2D (φ = 0.9) and 3D (φ = 0.72), euler elastic and pc2 elastic + gas_film, a step loop in which
every kernel the step calls from Python is wrapped by a timer (wall time of each call, summed
per kernel), and prints per kernel the wall time per step (µs) on each thread count and the
ratio; ``1p`` runs the threaded kernels on one thread, which measures their total work free
of scheduling (on a shared machine the only clean figure: two idle cores can at best halve
it). ``rest`` is the step's wall time not inside a timed kernel (the Python step loop, numpy
temporaries and copies). The wrappers cost ~0.3 µs a call, a few per cent of a step at 10^4
bubbles and less at 10^5. The load average is printed: a ratio means something only on idle
cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BACKEND = [os.path.join(ROOT, "backend")]  # --backend: another source tree's

CHILD = r"""
import json, sys, time
sys.path.insert(0, {here!r})
import numpy as np
from foamlab.engine import neighbors, integrators, geometry, dynamics
from foamlab.engine.effects import elastic, gas_film
from foamlab.engine.parallel import use_threads
from bench_engine import _sim

acc = {{}}
stack = []

def wrap(mod, name, label=None):
    f = getattr(mod, name)
    label = label or name
    def w(*a, **k):
        t = time.perf_counter()
        stack.append(0.0)
        try:
            return f(*a, **k)
        finally:
            dt = time.perf_counter() - t
            inner = stack.pop()
            if stack:
                stack[-1] += dt
            e = acc.setdefault(label, [0.0, 0])
            e[0] += dt - inner  # own time (nested timed calls excluded)
            e[1] += 1
    setattr(mod, name, w)

for n in ("_pair_geometry_par", "pair_geometry", "_max_shift", "_max_shift_par", "_incidence",
          "build_cells", "_cell_of_par", "_pairs_from_cells", "_owner_partition",
          "_pairs_from_cells_par", "check_finite_state", "wrap_positions",
          "_local_shift_ok", "_local_shift_ok_par", "_wrap_frac_par", "_reordered_pairs",
          "_reordered_pairs_par"):
    if hasattr(neighbors, n):
        wrap(neighbors, n)
from foamlab.engine import parallel as _parallel
for n in ("_zero_par",):
    if hasattr(_parallel, n):
        wrap(_parallel, n)
wrap(neighbors.PairList, "build", "PairList.build (rest)")
for n in ("elastic_forces_auto", "_elastic_owned", "fused_elastic_threaded", "_fused_owned",
          "_stitch", "fused_elastic_film", "fused_elastic_film_threaded", "_fused_film_owned"):
    wrap(elastic, n)
wrap(elastic, "fused_elastic_forces")
for n in ("film_rates_auto", "_film_owned"):
    wrap(gas_film, n)
for n in dir(integrators):
    if n.startswith("_") and (n.endswith("_par") or n in (
            "_axpy", "_ab2_predict", "_trapezoid_correct", "_trapezoid_correct_volumes",
            "_axpy_finite", "_pc2_predict", "_pc2_correct", "_euler_check")) and \
            callable(getattr(integrators, n)):
        wrap(integrators, n)
for n in ("_radii_from_volumes", "_radii_from_volumes_par"):
    wrap(geometry, n)
wrap(dynamics.StageDynamics, "upkeep", "upkeep (rest)")

dim, n, steps, pc2, k, force = {dim}, {n}, {steps}, {pc2}, {threads}, {force}
if force:  # the threaded kernels on one thread: their total work, free of scheduling
    import numba
    from foamlab.engine import parallel
    numba.set_num_threads(1)
    big = lambda size, minimum: size >= minimum
    for mod in (neighbors, integrators, geometry, elastic, gas_film, parallel):
        if hasattr(mod, "threaded"):
            mod.threaded = big
integ = {{"method": "pc2", "tol": 1e-6}} if pc2 else None
eff = ("elastic", "gas_film") if pc2 else ("elastic",)
sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72, eff, integ)
with use_threads(k):
    for _ in range(20):
        sim.integrator.step(dyn, sim.state)
    acc.clear()
    b0, e0 = sim.pairs.n_builds, dyn.n_evaluations
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        sim.integrator.step(dyn, sim.state)
    w, cp = time.perf_counter() - t, time.process_time() - c
print(json.dumps({{"wall": w, "cpu": cp, "acc": acc, "builds": sim.pairs.n_builds - b0,
                  "evals": dyn.n_evaluations - e0, "pairs": sim.pairs.n_pairs}}))
"""


THREADED = ("_elastic_owned", "_fused_owned", "_film_owned", "_fused_film_owned")


def run(dim, n, steps, pc2, spec):
    force = spec.endswith("p")
    threads = int(spec.rstrip("p"))
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(threads, 2 if force else 1)),
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=BACKEND[0])
    code = CHILD.format(here=HERE, dim=dim, n=n, steps=steps, pc2=pc2, threads=threads,
                        force=force)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=3600)
    if out.returncode:
        raise SystemExit(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--threads", default="1,1p,2",
                    help="thread counts; '1p': the threaded kernels run on one thread (their "
                    "total work: what two idle cores would share)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--cases", default="2e,2p,3e,3p")
    ap.add_argument("--backend", default=None, help="the foamlab package's parent folder "
                    "to measure (default: this tree's backend/)")
    a = ap.parse_args(argv)
    if a.backend:
        BACKEND[0] = a.backend
    ts = a.threads.split(",")
    for case in a.cases.split(","):
        dim, pc2 = int(case[0]), case[1] == "p"
        res = {t: [] for t in ts}
        load0 = " ".join(f"{v:.2f}" for v in os.getloadavg())
        for r in range(a.rounds):
            for t in (ts if r % 2 == 0 else ts[::-1]):
                res[t].append(run(dim, a.n, a.steps, pc2, t))
        best = {t: min(res[t], key=lambda x: x["wall"]) for t in ts}
        load1 = " ".join(f"{v:.2f}" for v in os.getloadavg())
        b = best[ts[0]]
        print(f"\n## {dim}D {'pc2 elastic+gas_film' if pc2 else 'euler elastic'}, N={a.n}, "
              f"{a.steps} steps, {b['evals']} evaluations, {b['builds']} builds, "
              f"{b['pairs']} pairs; load {load0} -> {load1}")
        print("| kernel | " + " | ".join(f"{t} thr: µs/step (calls/step)" for t in ts)
              + " | ratio |")
        print("|---|" + "---|" * len(ts) + "---|")
        names = sorted({k for t in ts for k in best[t]["acc"]},
                       key=lambda k: -max(best[t]["acc"].get(k, [0, 0])[0] for t in ts))
        rows = []
        for k in names:
            v = {t: best[t]["acc"].get(k, [0.0, 0]) for t in ts}
            rows.append((k, v))
        for t in ts:
            inside = sum(x[0] for x in best[t]["acc"].values())
            best[t]["acc"]["rest (Python, numpy)"] = [best[t]["wall"] - inside, a.steps]
        rows.append(("rest (Python, numpy)", {t: best[t]["acc"]["rest (Python, numpy)"]
                                              for t in ts}))
        rows.append(("**step (wall)**", {t: [best[t]["wall"], a.steps] for t in ts}))
        rows.append(("step (process CPU)", {t: [best[t]["cpu"], a.steps] for t in ts}))
        if "1p" in ts and "1" in ts:
            # Amdahl from the clean one-thread figures: the threaded kernels' work shared
            # by two idle cores (at best), the rest unchanged
            acc1p = best["1p"]["acc"]
            par = sum(v[0] for k, v in acc1p.items() if k.endswith("_par") or k in THREADED)
            est = best["1p"]["wall"] - par / 2
            print(f"# estimate for 2 idle cores: {1e6 * est / a.steps:.0f} µs/step, speed-up "
                  f"{best['1']['wall'] / est:.2f} (threaded kernels {par / best['1p']['wall']:.0%}"
                  f" of the 1p step; their work / the serial step "
                  f"{best['1p']['wall'] / best['1']['wall']:.2f})")
        for k, v in rows:
            us = {t: 1e6 * v[t][0] / a.steps for t in ts}
            cells = [f"{us[t]:.0f} ({v[t][1] / a.steps:.2f})" for t in ts]
            ratio = us[ts[0]] / us[ts[-1]] if us[ts[-1]] > 0 else float("nan")
            print(f"| {k} | " + " | ".join(cells) + f" | {ratio:.2f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
