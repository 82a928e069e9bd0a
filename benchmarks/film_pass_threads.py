"""The coarsening stage's pair pass alone: serial, and on owner blocks on one and two threads.

``python benchmarks/film_pass_threads.py [--dim 2] [--n 100000] [--reps 100]``

Builds the engine benchmark's random foam (elastic + gas_film, pc2, 20 steps on two
threads), then calls, in random order ``--reps`` times each, in one process:

- ``serial``: :func:`foamlab.engine.effects.elastic.fused_elastic_film`, the one-thread pass;
- ``owned, 1 thread`` / ``owned, 2 threads``: :func:`fused_elastic_film_threaded` (the owner
  blocks of a two-thread run) with numba on one thread and on two;
- with ``--owners 1,2,4``: the same two for each count of owner blocks per thread.

Every variant's forces, fluxes and energy are first compared byte for byte with the
serial pass's. Printed: median ms of each, and serial / owned on 2 (what a second core buys
the pass), owned on 1 / owned on 2 (how the owner blocks scale) and owned on 1 / serial
(their work over the serial pass's).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))

import numba  # noqa: E402
import numpy as np  # noqa: E402


def main(argv=None) -> None:
    from bench_engine import _sim

    from foamlab.engine import parallel as par
    from foamlab.engine.effects import elastic as el
    from foamlab.engine.parallel import use_threads

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3))
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--owners", default=str(par.OWNERS_PER_THREAD),
                    help="owner blocks per thread, comma-separated")
    args = ap.parse_args(argv)
    if numba.config.NUMBA_NUM_THREADS < 2:
        ap.error("needs two threads (NUMBA_NUM_THREADS >= 2)")
    owners = [int(v) for v in args.owners.split(",")]
    sim, dyn = _sim(args.n, args.dim, 0.9 if args.dim == 2 else 0.72, ("elastic", "gas_film"),
                    {"method": "pc2", "tol": 1e-6})
    with use_threads(2):
        for _ in range(20):
            sim.integrator.step(dyn, sim.state)
    st, pairs = sim.state, sim.pairs
    x, rad, box, tilt = st.x, st.rad, np.asarray(st.box, float), float(st.tilt)
    out, dv = np.zeros_like(x), np.zeros(x.shape[0])

    def serial():
        numba.set_num_threads(2)  # (the serial pass ignores it)
        out[:] = 0.0
        dv[:] = 0.0
        return el.fused_elastic_film(x, rad, pairs.pi, pairs.pj, pairs.m, box, tilt, 1.0, 1.0,
                                     1.0, out, dv)

    def owned(k, opt):
        def f():
            par.OWNERS_PER_THREAD = opt
            numba.set_num_threads(k)
            out[:] = 0.0
            dv[:] = 0.0
            return el.fused_elastic_film_threaded(x, rad, pairs, box, tilt, 1.0, 1.0, 1.0, out,
                                                  dv)
        return f

    fs = {"serial": serial}
    for opt in owners:
        for k in (1, 2):
            fs[(k, opt)] = owned(k, opt)
    keep = par.OWNERS_PER_THREAD
    try:
        with use_threads(2):
            e0 = serial()
            ref = (out.copy(), dv.copy())
            for name, f in fs.items():
                e = f()
                if e != e0 or not (np.array_equal(out, ref[0]) and np.array_equal(dv, ref[1])):
                    raise SystemExit(f"{name}: not the serial pass's bits")
            times = {name: [] for name in fs}
            rng = np.random.default_rng(0)
            names = list(fs)
            for _ in range(args.reps):
                for i in rng.permutation(len(names)):
                    t = time.perf_counter()
                    fs[names[i]]()
                    times[names[i]].append(time.perf_counter() - t)
    finally:
        par.OWNERS_PER_THREAD = keep
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    med = {name: 1e3 * float(np.median(v)) for name, v in times.items()}
    print(f"{args.dim}D, N = {args.n}, {pairs.n_pairs} pairs, {args.reps} calls each, load "
          f"{os.getloadavg()[0]:.2f}; serial pass {med['serial']:.3f} ms (median)")
    print("| owner blocks a thread | owned, 1 thread (ms) | owned, 2 threads (ms) | serial / "
          "owned on 2 | owned on 1 / on 2 | owned on 1 / serial |")
    print("|---|---|---|---|---|---|")
    for opt in owners:
        a, b = med[(1, opt)], med[(2, opt)]
        print(f"| {opt} | {a:.3f} | {b:.3f} | {med['serial'] / b:.2f} | {a / b:.2f} | "
              f"{a / med['serial']:.2f} |")


if __name__ == "__main__":
    main()
