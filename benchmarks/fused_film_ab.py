"""Coarsening steps with the elastic forces and the film fluxes in one pass over the pairs
against the three passes (stored pair geometry, forces, fluxes), in one process.

``python benchmarks/fused_film_ab.py DIM N THREADS [STEPS]`` runs one pc2 simulation of
elastic + gas_film (the engine benchmark's random foam, 20 steps first) and takes each step
with :data:`foamlab.engine.effects.elastic.FUSE_FILM` on or off at random (the same
trajectory either way: both give the same bits), timing the steps without a pair-list build;
prints ms per step of each (mean and median) and their ratio. On one thread "on" is
:func:`fused_elastic_film`, on more :func:`fused_elastic_film_threaded` (one parallel region
an evaluation instead of three).
"""

from __future__ import annotations

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))

import numpy as np  # noqa: E402
from fused_step_ab import random_ab_steps  # noqa: E402

from foamlab.engine.effects import elastic as el  # noqa: E402
from foamlab.engine.parallel import use_threads  # noqa: E402


def run(dim: int, n: int, threads: int, count: int) -> None:
    from bench_engine import _sim

    sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72, ("elastic", "gas_film"),
                    {"method": "pc2", "tol": 1e-6})
    def use(v):
        el.FUSE_FILM = v == "one pass"

    with use_threads(threads):
        for _ in range(20):
            sim.integrator.step(dyn, sim.state)
        times, builds = random_ab_steps(sim, dyn, use, ("three passes", "one pass"), count)
    el.FUSE_FILM = True
    a, b = (np.asarray(times[k]) for k in ("three passes", "one pass"))
    print(f"| {dim}D | {n} | {threads} | {a.mean():.2f} / {np.median(a):.2f} | "
          f"{b.mean():.2f} / {np.median(b):.2f} | {a.mean() / b.mean():.3f} / "
          f"{np.median(a) / np.median(b):.3f} | {a.size} / {b.size} ({builds} with a build "
          f"left out) |", flush=True)


def main(argv) -> None:
    if len(argv) < 3:
        raise SystemExit(__doc__)
    print("| dim | N | threads | three passes: ms a step, mean / median | one pass | "
          "speed-up, mean / median | steps |")
    print("|---|---|---|---|---|---|---|")
    run(int(argv[0]), int(argv[1]), int(argv[2]), int(argv[3]) if len(argv) > 3 else 200)


if __name__ == "__main__":
    main(sys.argv[1:])
