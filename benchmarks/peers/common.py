"""The peers' shared workload: the engine's euler elastic 2D benchmark (benchmarks/bench_engine.py).

N disks in a periodic square box at area fraction phi = 0.90; radii Gaussian, mean 0.006 and
standard deviation 0.21 of it (clipped below at 0.002), positions uniform, both from
``numpy.random.default_rng(seed)``; the harmonic overlap force ``F0 (1 - d/s)`` with ``s = R_i +
R_j`` and F0 = 0.006 (= the mean radius, the engine's unit); overdamped with mu0 = 1; explicit
Euler, dt = 0.1. A particle-step is one disk advanced one step.
"""

from __future__ import annotations

import numpy as np

PHI, RMEAN, CV, RMIN = 0.90, 0.006, 0.21, 0.002
F0, MU0, DT = 0.006, 1.0, 0.1
SKIN = 0.2 * RMEAN


def workload(n: int, seed: int = 1):
    """(radii [n], box side L, positions [n, 2])."""
    rng = np.random.default_rng(seed)
    rad = np.clip(rng.normal(RMEAN, RMEAN * CV, n), RMIN, None)
    side = float(np.sqrt(np.pi * np.sum(rad**2) / PHI))
    x = rng.uniform(0.0, side, (n, 2))
    return rad, side, x


def report(code: str, n: int, steps: int, wall: float, **extra) -> None:
    """One result line, parsed by benchmarks/bench_peers.py."""
    more = " ".join(f"{k}={v}" for k, v in extra.items())
    print(f"{code} N={n} steps={steps} wall={wall:.3f}s particle-steps/s={n * steps / wall:.4e}"
          + (f" {more}" if more else ""), flush=True)
