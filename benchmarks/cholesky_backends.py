"""The quasistatic Hessian's factorisation backends on real contact networks
(docs/benchmarks.md "Quasistatic, seventh round").

For each N the paper's protocol at phi = 0.90 is prepared (the state is kept in ``--states``,
as ``quasistatic_profile.py`` keeps it), and the Hessian of its elastic energy on the pair
list's pattern is built as the quasistatic integrator builds it, plus ``--shift`` times its
mean diagonal (so that it is positive definite). Each backend then analyses the pattern
once, then the backends take turns, ``--repeat`` rounds of one factorisation and one solve
each (the host's speed drifts: turns keep that out of the ratios); printed: the setup
(analysis), the smallest and the median factorisation, and the median solve, in ms, with
the residual. Backends: ``native`` (this checkout's ``engine/sparse_cholesky.py``),
``scipy`` (SuperLU), with the mkl package ``pardiso``, and with ``--before FILE`` a
``sparse_cholesky.py`` of another checkout (``before``). Run with ``OMP_NUM_THREADS=1`` (and
the same for MKL and OpenBLAS) for one core: ``python benchmarks/cholesky_backends.py
--sizes 300,1000,3000 --states /tmp/states``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np


def hessian(n: int, states: str):
    from quasistatic_profile import prepared

    from foamlab.engine.quasistatic import _hessian_values, hessian_pattern
    from foamlab.engine.simulation import Simulation

    base = prepared(n, 0.9, 1, os.path.join(states, f"state{n}.json"))
    sim = Simulation(base)
    st, pl = sim.state, sim.pairs  # the run's own pair list (its skin)
    pl.ensure(st.x, st.rad, st.box, st.tilt)
    r, d, s = pl.geometry(st.x, st.rad, st.box, st.tilt)
    indptr, indices, rank = hessian_pattern(pl.pi, pl.pj, st.n, st.x.shape[1])
    vals = _hessian_values(r, d, s, pl.pi, pl.pj, rank, indptr, st.n, 1.0, 0.0)
    return indptr, indices, vals


def make(backend: str, indptr, indices, before):
    """A factorisation object of ``backend`` on the pattern (``before``: the other
    checkout's module)."""
    from foamlab.engine.quasistatic import _new_factor

    if backend == "before":
        return before.CholeskyPattern(indptr, indices, indptr.shape[0] - 1)
    return _new_factor(indptr, indices, backend)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="300,1000,3000")
    ap.add_argument("--states", default=".", help="folder of the prepared states (JSON)")
    ap.add_argument("--shift", type=float, default=0.1, help="diagonal shift / mean diagonal")
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--backends", default="native,pardiso,scipy",
                    help="comma list of native, pardiso, scipy, before")
    ap.add_argument("--before", default="", help="a sparse_cholesky.py to compare (before)")
    args = ap.parse_args(argv)
    before = None
    if args.before:
        import importlib.util

        spec = importlib.util.spec_from_file_location("sparse_cholesky_before", args.before)
        before = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = before  # (numba's cache looks the module up by name)
        spec.loader.exec_module(before)
        if "before" not in args.backends.split(","):
            args.backends += ",before"
    from foamlab.engine.rheology.direct import pardiso_available

    print(f"{'N':>6} {'dofs':>6} {'backend':>8} {'setup ms':>12} {'factor ms min':>14} "
          f"{'median':>8} {'solve ms':>9} {'residual':>9}")
    import scipy.sparse as sp

    for n in (int(v) for v in args.sizes.split(",") if v):
        indptr, indices, vals = hessian(n, args.states)
        m = indptr.shape[0] - 1
        rows = np.repeat(np.arange(m), np.diff(indptr))
        diag = indices == rows
        vals = vals.copy()
        vals[diag] += args.shift * vals[diag].mean()
        up = sp.csr_matrix((vals, indices, indptr), shape=(m, m))
        full = up + sp.triu(up, 1).T
        rhs = np.random.default_rng(0).normal(size=m)
        facs = {}
        for be in (b for b in args.backends.split(",") if b):
            if be == "pardiso" and not pardiso_available():
                continue
            make(be, indptr, indices, before).factor(vals)  # compile
            t0 = time.perf_counter()
            facs[be] = make(be, indptr, indices, before)
            setup = time.perf_counter() - t0
            assert facs[be].factor(vals), "not positive definite: raise --shift"
            facs[be].solve(rhs)
            facs[be].times = ([], [], setup)
        for _ in range(args.repeat):
            for fac in facs.values():
                t0 = time.perf_counter()
                fac.factor(vals)
                t1 = time.perf_counter()
                fac.solve(rhs)
                fac.times[0].append(t1 - t0)
                fac.times[1].append(time.perf_counter() - t1)
        for be, fac in facs.items():
            tf, ts, setup = fac.times
            res = float(np.abs(full @ fac.solve(rhs) - rhs).max() / np.abs(rhs).max())
            print(f"{n:>6} {m:>6} {be:>8} {1e3 * setup:>12.2f} {1e3 * min(tf):>14.2f} "
                  f"{1e3 * statistics.median(tf):>8.2f} {1e3 * statistics.median(ts):>9.3f} "
                  f"{res:>9.1e}", flush=True)


if __name__ == "__main__":
    main()
