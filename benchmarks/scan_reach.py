"""The pair-list scan with each cell's reach from its own largest radius, against the reach
from the largest radius of all, in one process.

``python benchmarks/scan_reach.py [--sizes 10000,100000] [--dims 3,2] [--reps 0]``

The orthogonal-box scan skips a neighbour cell whose nearest point is ``R_i + skin + R_c``
away or more, ``R_c`` the largest radius in that cell (:func:`_cell_rmax`). Before, ``R_c``
was the largest radius of the foam. Both are the same compiled kernel here: the old rule is
the kernel given the largest radius of all for every cell. For the engine benchmark's random
foams after 100 steps (euler elastic; 2D φ = 0.9, 3D φ = 0.72), printed per size: the
candidates and the cells visited a bubble under each rule, the pairs (the same list, checked
byte for byte), and the scan's median time under each rule, taking turns.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
from bench_engine import _sim  # noqa: E402
from numba import njit  # noqa: E402

from foamlab.engine import neighbors as nb  # noqa: E402


@njit(cache=True)
def _scan(x, s, rad, box, ncell, skin, cell_of, start, order, pi, pj, m, rmax, crmax):
    count = np.int64(0)
    for i in range(x.shape[0]):
        count = nb._scan_bubble_wrapped(i, x, s, rad, box, ncell, skin, rmax, crmax, cell_of,
                                        start, order, pi, pj, m, count, np.int64(0),
                                        pi.shape[0])
    return count


@njit(cache=True)
def _visits(x, s, rad, box, ncell, skin, cell_of, start, order, crmax):
    """(candidates, cells) the scan visits under the reach of ``crmax``: the kernel's own
    tests, counted (bubbles j > i of every cell that is not skipped)."""
    n, dim = x.shape
    cand = 0
    cells = 0
    ncx, ncy, ncz = ncell[0], ncell[1], ncell[2] if dim == 3 else 1
    for i in range(n):
        c = cell_of[i]
        cc = (c % ncx, (c // ncx) % ncy, c // (ncx * ncy))
        gl = np.zeros(3)
        gh = np.zeros(3)
        for a in range(dim):
            gl[a], gh[a] = nb._cell_gaps(s[i, a], cc[a], ncell[a], box[a])
        for iz in range(3 if dim == 3 else 1):
            gz = 0.0 if dim == 2 else (gl[2] if iz == 0 else (0.0 if iz == 1 else gh[2]))
            nz = (cc[2] + iz - 1) % ncz if dim == 3 else 0
            for iy in range(3):
                gy = gl[1] if iy == 0 else (0.0 if iy == 1 else gh[1])
                ny = (cc[1] + iy - 1) % ncy
                for ix in range(3):
                    gx = gl[0] if ix == 0 else (0.0 if ix == 1 else gh[0])
                    nx = (cc[0] + ix - 1) % ncx
                    k = nx + ncx * (ny + ncy * nz)
                    reach = rad[i] + crmax[k] + skin
                    if gx + gy + gz >= reach * reach:
                        continue
                    cells += 1
                    for q in range(start[k], start[k + 1]):
                        cand += order[q] > i
    return cand, cells


def run(dim: int, n: int, reps: int) -> None:
    phi = 0.72 if dim == 3 else 0.9
    sim, dyn = _sim(n, dim, phi)
    for _ in range(100):
        sim.integrator.step(dyn, sim.state)
    st, pl = sim.state, sim.pairs
    x, rad, box = st.x, st.rad, st.box
    ncell = nb.cell_grid(box, 0.0, 2.0 * float(rad.max()) + pl.skin, n)
    s = (x / box) % 1.0
    cell_of, start, order = nb._build_cells(s, ncell)
    rmax, crmax = nb._cell_rmax(rad, cell_of, start.shape[0] - 1)
    rules = {"largest of all": np.full_like(crmax, rmax), "the cell's own": crmax}
    cap = 20 * n
    pi = np.empty(cap, np.int32)
    pj = np.empty(cap, np.int32)
    m = np.empty((cap, dim), np.int8)
    lists = []
    for reach in rules.values():
        c = _scan(x, s, rad, box, ncell, pl.skin, cell_of, start, order, pi, pj, m, rmax, reach)
        lists.append((c, pi[:c].tobytes(), pj[:c].tobytes(), m[:c].tobytes()))
    same = lists[0] == lists[1]
    times = {k: [] for k in rules}
    reps = reps or max(5, 300_000 // n)
    names = list(rules)
    for r in range(reps):
        for k in (names if r % 2 == 0 else names[::-1]):
            t0 = time.perf_counter()
            _scan(x, s, rad, box, ncell, pl.skin, cell_of, start, order, pi, pj, m, rmax,
                  rules[k])
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    row = [f"{dim}D", str(n), f"{lists[0][0] / n:.2f}", "yes" if same else "NO"]
    for k in names:
        cand, cells = _visits(x, s, rad, box, ncell, pl.skin, cell_of, start, order, rules[k])
        row += [f"{cand / n:.1f}", f"{cells / n:.2f}", f"{med[k] * 1e3:.2f}"]
    row.append(f"{med[names[0]] / med[names[1]]:.3f}")
    print("| " + " | ".join(row) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--dims", default="3,2")
    ap.add_argument("--reps", type=int, default=0, help="scans under each rule (0: by size)")
    a = ap.parse_args()
    print("| dim | N | pairs a bubble | same list | candidates a bubble (largest of all) | "
          "cells a bubble | scan ms | candidates (the cell's own) | cells | scan ms | "
          "speed-up |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for dim in (int(d) for d in a.dims.split(",")):
        for n in (int(v) for v in a.sizes.split(",")):
            run(dim, n, a.reps)


if __name__ == "__main__":
    main()
