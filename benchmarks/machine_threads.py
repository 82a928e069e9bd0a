"""What a second thread can buy on this machine, independent of foamlab's kernels.

Five numba loops, each run on 1 and 2 (or ``--threads``) threads in one process, interleaved,
best of ``--rounds``:

- ``compute``: a dependent chain of multiply-adds per element, no memory traffic (the
  arithmetic ceiling: 2 threads should give 2.0x on two real cores);
- ``ports``: twelve independent multiply-add chains per element, no memory traffic: bound by
  the core's floating-point ports, not by latency. Two hyperthreads of one physical core
  share those ports (about 1.0-1.2x on two threads), two cores do not (2.0x); ``compute``
  scales on both, since one chain leaves the ports mostly idle;
- ``triad``: ``a[i] = b[i] + s * c[i]`` over arrays far larger than the caches (memory
  bandwidth);
- ``gather``: ``out[i] = sum of x[idx[i, k]]`` with ``idx`` a fixed random neighbour table of
  ``--k`` entries a row (the access pattern of the pair kernels: scattered reads);
- ``gather_sorted``: the same with ``idx`` of neighbours near ``i`` (a spatially sorted
  system: what a cell-ordered foam reads);
- ``region after a gap``: the time to run a tiny parallel region (a few microseconds of work)
  after the calling thread has worked alone for 0, 100, 500 or 2000 µs, median and 90th
  percentile of 300: what waking the other threads costs. The engine's wait policy applies
  (``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets a policy or ``GOMP_SPINCOUNT``);
  a step runs 10-20 such regions, so this is the threads' fixed cost per step.

Array sizes are set by ``--n`` (elements; default 10^5, the size of the engine's thread
benchmark, and 10^7 for the triad). Run at a quiet moment: ``python benchmarks/machine_threads.py``.
The ratios show whether the machine's two cores scale on compute, on bandwidth and on
scattered reads, which bounds what threaded kernels can reach (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import time

try:  # the engine's wait policy (set before numba's OpenMP layer loads)
    import foamlab.engine.parallel  # noqa: F401
except ImportError:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402


@njit(parallel=True, cache=True)
def compute(a, reps):
    out = 0.0
    for i in prange(a.size):
        v = a[i]
        for _ in range(reps):
            v = v * 0.999999 + 1e-7
        out += v
    return out


@njit(parallel=True, cache=True)
def ports(a, reps):
    out = 0.0
    for i in prange(a.size):
        v0 = a[i]
        v1, v2, v3, v4, v5 = v0 + 0.1, v0 + 0.2, v0 + 0.3, v0 + 0.4, v0 + 0.5
        v6, v7, v8, v9, v10, v11 = v0 + 0.6, v0 + 0.7, v0 + 0.8, v0 + 0.9, v0 + 1.0, v0 + 1.1
        for _ in range(reps):  # written out: twelve registers, no memory (an array would be)
            v0 = v0 * 0.999999 + 1e-7
            v1 = v1 * 0.999999 + 1e-7
            v2 = v2 * 0.999999 + 1e-7
            v3 = v3 * 0.999999 + 1e-7
            v4 = v4 * 0.999999 + 1e-7
            v5 = v5 * 0.999999 + 1e-7
            v6 = v6 * 0.999999 + 1e-7
            v7 = v7 * 0.999999 + 1e-7
            v8 = v8 * 0.999999 + 1e-7
            v9 = v9 * 0.999999 + 1e-7
            v10 = v10 * 0.999999 + 1e-7
            v11 = v11 * 0.999999 + 1e-7
        out += v0 + v1 + v2 + v3 + v4 + v5 + v6 + v7 + v8 + v9 + v10 + v11
    return out


@njit(parallel=True, cache=True)
def triad(a, b, c, s):
    for i in prange(a.size):
        a[i] = b[i] + s * c[i]


@njit(parallel=True, cache=True)
def gather(out, x, idx):
    n, k = idx.shape
    for i in prange(n):
        acc = 0.0
        for q in range(k):
            j = idx[i, q]
            acc += x[j, 0] * x[j, 1] + x[j, 2]
        out[i] = acc


@njit(parallel=True, cache=True)
def tiny_region(a):
    n = a.shape[0]
    for b in prange(2):
        acc = 0.0
        for i in range(b * n // 2, (b + 1) * n // 2):
            acc += a[i]
        a[b * n // 2] += 0.0 * acc


def _busy(seconds):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def region_after_gap(k, gap_us, calls=300):
    """(median, 90th percentile) in µs of one tiny_region call on k threads after gap_us of
    work by the calling thread alone."""
    numba.set_num_threads(k)
    a = np.ones(2000)
    t = []
    for _ in range(calls):
        _busy(gap_us * 1e-6)
        t0 = time.perf_counter()
        tiny_region(a)
        t.append(time.perf_counter() - t0)
    t.sort()
    return 1e6 * t[calls // 2], 1e6 * t[(9 * calls) // 10]


def best(fn, rounds):
    t = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=100_000, help="elements of compute and gather")
    ap.add_argument("--n-triad", type=int, default=10_000_000)
    ap.add_argument("--k", type=int, default=12, help="neighbours a row in gather")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=20, help="calls per timed round (gather)")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    rng = np.random.default_rng(1)
    n = args.n
    a = rng.random(n)
    ta, tb, tc = (np.zeros(args.n_triad), rng.random(args.n_triad), rng.random(args.n_triad))
    x = rng.random((n, 3))
    out = np.zeros(n)
    idx_rand = rng.integers(0, n, size=(n, args.k)).astype(np.int32)
    near = np.arange(n)[:, None] + rng.integers(-30, 31, size=(n, args.k))
    idx_near = np.mod(near, n).astype(np.int32)
    cases = {
        "compute": lambda: compute(a, 200),
        "ports": lambda: ports(a, 200),
        "triad": lambda: triad(ta, tb, tc, 3.0),
        "gather": lambda: [gather(out, x, idx_rand) for _ in range(args.repeat)],
        "gather_sorted": lambda: [gather(out, x, idx_near) for _ in range(args.repeat)],
    }
    for fn in cases.values():  # compile and warm
        fn()
    res = {c: {} for c in cases}
    for _ in range(2):  # two interleaved passes over the thread counts
        for k in threads:
            numba.set_num_threads(k)
            for c, fn in cases.items():
                t = best(fn, args.rounds)
                res[c][k] = min(res[c].get(k, t), t)
    print(f"cores {os.cpu_count()}, numba threading layer {numba.threading_layer()}, "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"{'loop':<15}" + "".join(f"{f'{k} thr (s)':>12}" for k in threads)
          + "".join(f"{f'x{k}':>8}" for k in threads[1:]))
    for c in cases:
        t1 = res[c][threads[0]]
        print(f"{c:<15}" + "".join(f"{res[c][k]:>12.4g}" for k in threads)
              + "".join(f"{t1 / res[c][k]:>8.2f}" for k in threads[1:]))
    tri = res["triad"]
    for k in threads:
        print(f"triad bandwidth, {k} thread(s): {3 * 8 * args.n_triad / tri[k] / 1e9:.1f} GB/s")
    tiny_region(np.ones(2000))
    policy = os.environ.get("OMP_WAIT_POLICY", "(unset)")
    spin = os.environ.get("GOMP_SPINCOUNT", "(unset)")
    print(f"region after a gap (OMP_WAIT_POLICY {policy}, GOMP_SPINCOUNT {spin}): "
          "median / 90th percentile, µs")
    for gap in (0, 100, 500, 2000):
        cells = []
        for k in threads:
            med, p90 = region_after_gap(k, gap)
            cells.append(f"{k} thr {med:7.1f} / {p90:7.1f}")
        print(f"  gap {gap:5d} µs: " + "   ".join(cells))


if __name__ == "__main__":
    main()
