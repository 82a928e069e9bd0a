"""What a second thread can buy on this machine, independent of foamlab's kernels.

Four numba loops, each run on 1 and 2 (or ``--threads``) threads in one process, interleaved,
best of ``--rounds``:

- ``compute``: a dependent chain of multiply-adds per element, no memory traffic (the
  arithmetic ceiling: 2 threads should give 2.0x on two real cores);
- ``triad``: ``a[i] = b[i] + s * c[i]`` over arrays far larger than the caches (memory
  bandwidth);
- ``gather``: ``out[i] = sum of x[idx[i, k]]`` with ``idx`` a fixed random neighbour table of
  ``--k`` entries a row (the access pattern of the pair kernels: scattered reads);
- ``gather_sorted``: the same with ``idx`` of neighbours near ``i`` (a spatially sorted
  system: what a cell-ordered foam reads).

Array sizes are set by ``--n`` (elements; default 10^5, the size of the engine's thread
benchmark, and 10^7 for the triad). Run at a quiet moment: ``python benchmarks/machine_threads.py``.
The ratios show whether the machine's two cores scale on compute, on bandwidth and on
scattered reads, which bounds what threaded kernels can reach (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np
from numba import njit, prange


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


if __name__ == "__main__":
    main()
