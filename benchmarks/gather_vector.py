"""Would a vectorised pair-geometry loop be faster? LLVM against the scalar loop, one process.

``python benchmarks/gather_vector.py [--n 10000] [--rounds 40]``

The pair passes read each pair's two bubbles at scattered addresses (``x[pi[q]]``,
``x[pj[q]]``). LLVM's loop vectoriser gives up on such loops ("cannot identify array
bounds": it cannot prove that the stores do not alias the gathered reads). Told that no two
array arguments alias (numba's internal ``noalias`` flag, which its parallel gufuncs set, here
forced on for one copy of the loop only), it vectorises the loop with AVX gather
instructions. This script compiles the same structure-of-arrays loop both ways, checks that
the two give the same bits, and times them in turns on the pair list of a relaxed 3D foam
(φ = 0.72, the engine benchmark's), beside the engine's own geometry loop
(:func:`foamlab.engine.neighbors.pair_geometry`, array of structures, scalar). Printed: the
instructions found in the two loops' machine code and ns a pair (median and best of
``--rounds``).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

SRC = '''
def geo(x0, x1, x2, rad, pi, pj, m0, m1, m2, lx, ly, lz, sh, r0, r1, r2, d, s):
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        rx = x0[j] - x0[i] + m0[q] * lx + m1[q] * sh
        ry = x1[j] - x1[i] + m1[q] * ly
        rz = x2[j] - x2[i] + m2[q] * lz
        r0[q] = rx
        r1[q] = ry
        r2[q] = rz
        d[q] = math.sqrt(rx * rx + ry * ry + rz * rz)
        s[q] = rad[i] + rad[j]
'''


def _compile(noalias: bool):
    """The loop of SRC as a new dispatcher; with ``noalias``, every compilation while the
    returned restore() has not been called sets numba's noalias flag."""
    from numba.core import cpu

    ns = {"math": math}
    exec(SRC, ns)  # noqa: S102 - a fixed source: one function, compiled twice
    orig = cpu.CPUTargetOptions.finalize

    def restore():
        cpu.CPUTargetOptions.finalize = orig

    if noalias:
        def finalize(self, flags, options):
            orig(self, flags, options)
            flags.noalias = True

        cpu.CPUTargetOptions.finalize = finalize
    return njit(ns["geo"]), restore


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--rounds", type=int, default=40)
    args = ap.parse_args(argv)
    from bench_engine import _sim

    from foamlab.engine.neighbors import pair_geometry

    sim, dyn = _sim(args.n, 3, 0.72, ("elastic",), None)
    for _ in range(30):
        sim.integrator.step(dyn, sim.state)
    pl, x, rad, box = sim.pairs, sim.state.x, sim.state.rad, sim.state.box
    p = pl.n_pairs
    xs = [np.ascontiguousarray(x[:, k]) for k in range(3)]
    ms = [np.ascontiguousarray(pl.m[:, k]) for k in range(3)]
    out = [np.empty(p) for _ in range(5)]
    call = (*xs, rad, pl.pi, pl.pj, *ms, box[0], box[1], box[2], 0.0, *out)
    scalar, _ = _compile(False)
    scalar(*call)  # compiled before the flag is forced
    ref = [o.copy() for o in out]
    vect, restore = _compile(True)
    try:
        vect(*call)  # compiled with the flag
    finally:
        restore()
    same = all(np.array_equal(a.view(np.int64), b.view(np.int64))
               for a, b in zip(ref, out, strict=True))
    r, d, s = np.empty((p, 3)), np.empty(p), np.empty(p)
    aos = (x, rad, pl.pi, pl.pj, pl.m, np.asarray(box, dtype=np.float64), 0.0, r, d, s)
    pair_geometry(*aos)
    codes = {"scalar (SoA)": lambda: scalar(*call), "noalias, vectorised (SoA)":
             lambda: vect(*call), "engine pair_geometry (AoS)": lambda: pair_geometry(*aos)}
    for name, f in (("scalar (SoA)", scalar), ("noalias, vectorised (SoA)", vect)):
        asm = "".join(f.inspect_asm().values())
        found = {k: len(re.findall(r"\b" + k + r"\b", asm))
                 for k in ("vsqrtpd", "vsqrtsd", "vgatherqpd", "vgatherdpd")}
        print(f"{name}: {found}")
    print(f"N = {args.n}, {p} pairs; vectorised loop gives the scalar loop's bits: {same}")
    times = {k: [] for k in codes}
    names = list(codes)
    for rnd in range(args.rounds):
        for k in names[rnd % len(names):] + names[:rnd % len(names)]:  # in turns
            t = time.perf_counter()
            codes[k]()
            times[k].append(time.perf_counter() - t)
    base = np.median(times["scalar (SoA)"])
    for k, v in times.items():
        print(f"{k:<28} median {np.median(v) / p * 1e9:6.2f} ns a pair, best "
              f"{np.min(v) / p * 1e9:6.2f}; median against the scalar SoA loop "
              f"{np.median(v) / base:.2f}x")


if __name__ == "__main__":
    main()
