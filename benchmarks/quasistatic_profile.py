"""Where the quasistatic integrator's time goes (docs/benchmarks.md "Quasistatic, fourth round").

Runs one quasistatic coarsening window from the prepared paper state (as
``bench_quasistatic.py``) with timers around the parts of a step: the Newton continuation,
the gradient flow (avalanches), the numerical factorisations and triangular solves, the
elastic force evaluations, the film-flux evaluations; the rest is Python overhead. The
times are exclusive (a factorisation inside a flow counts as a factorisation). Also
counted: gas steps accepted and rejected by reason (error estimate above tol, a
rearrangement ("jump": shrunk to dt_star_event), a failed equilibration, a negative volume,
a landing retake), flows and flow steps, and the contacts born and lost per accepted step.
Run: ``python benchmarks/quasistatic_profile.py [--n 300] [--window 0.3]
[--set avalanche_flow=explicit ...]``; ``--state FILE`` keeps the prepared scene (JSON).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import time

import numpy as np


class Timers:
    """Exclusive CPU time per category (a stack of running timers)."""

    def __init__(self):
        self.excl = collections.Counter()
        self.calls = collections.Counter()
        self.stack = []

    def wrap(self, owner, name, cat):
        fn = getattr(owner, name)
        timers = self

        def wrapped(*a, **k):
            t0 = time.process_time()
            timers.stack.append(0.0)
            try:
                return fn(*a, **k)
            finally:
                dt = time.process_time() - t0
                child = timers.stack.pop()
                timers.excl[cat] += dt - child
                timers.calls[cat] += 1
                if timers.stack:
                    timers.stack[-1] += dt

        setattr(owner, name, wrapped)


def prepared(n, phi, seed, path):
    from foamlab.scene import load_scene

    if path and os.path.exists(path):
        with open(path) as fh:
            return load_scene(json.load(fh))
    from bench_quasistatic import prepared as prep

    base = prep(n, phi, seed)
    if path:
        with open(path, "w") as fh:
            json.dump(base.model_dump(mode="json"), fh)
    return base


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--window", type=float, default=0.3)
    ap.add_argument("--state", default="")
    ap.add_argument("--set", action="append", default=[],
                    help="integrator.quasistatic field=value (repeatable)")
    ap.add_argument("--no-timers", action="store_true", help="counts only (no wrappers)")
    ap.add_argument("--warm", action="store_true", help="compile on a short run first")
    ap.add_argument("--pc2", type=float, default=0.0,
                    help="run explicit pc2 at this epsilon instead (CPU and wall only)")
    ap.add_argument("--save", default="", help="write the end state (ids, radii, z) here")
    args = ap.parse_args(argv)
    from bench_quasistatic import variant

    from foamlab.engine import quasistatic as qm
    from foamlab.engine.dynamics import StageDynamics
    from foamlab.engine.simulation import Simulation

    base = prepared(args.n, args.phi, 1, args.state)
    if args.pc2:
        sim = Simulation(variant(base, "pc2", args.pc2, args.window, {}))
        c0, w0 = time.process_time(), time.perf_counter()
        done = [f for f in sim.frames() if f.kind == "done"][0].data
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        st = done["stages"][-1]
        print("RESULT " + json.dumps({"n": done["n_final"], "cpu": cpu, "wall": wall,
                                      "acc": st["steps_accepted"],
                                      "rej": st["steps_rejected"]}))
        return
    qs = {"tol": 1e-6, "ftol": 1e-8}
    for kv in args.set:
        k, v = kv.split("=", 1)
        try:
            qs[k] = json.loads(v)
        except json.JSONDecodeError:
            qs[k] = v
    if args.warm:
        sim = Simulation(variant(base, "quasistatic", 1e-3, 0.002, qs))
        list(sim.frames())
    tm = Timers()
    if not args.no_timers:
        eq = qm.Equilibrium
        tm.wrap(eq, "_newton", "newton")
        tm.wrap(eq, "_flow", "flow")
        for name in ("_explicit_flow",):
            if hasattr(eq, name):
                tm.wrap(eq, name, "explicit flow")
        tm.wrap(eq, "_forces", "elastic forces")
        tm.wrap(eq, "_matrix", "hessian values")
        tm.wrap(eq, "_superlu", "superlu (inertia)")
        from foamlab.engine.rheology.direct import SymmetricFactor
        from foamlab.engine.sparse_cholesky import CholeskyPattern

        for cls in (SymmetricFactor, CholeskyPattern, qm._LUSolve):
            if hasattr(cls, "factor"):
                tm.wrap(cls, "factor", "factorisation")
            tm.wrap(cls, "solve", "solve")
        tm.wrap(StageDynamics, "evaluate", "flux evaluate")
    # attempts and their outcomes
    log = []
    att = qm.Quasistatic._attempt

    def attempt(self, dyn, state, h):
        fs0 = self.eq.total_steps
        err, why = att(self, dyn, state, h)
        ok = (err <= self.tol or self._event_taken) and not why
        log.append((h * self.eps, err, why or ("error" if not ok else ""), ok,
                    self.eq.total_steps - fs0, self._event_taken))
        return err, why

    qm.Quasistatic._attempt = attempt
    # contacts born/lost between accepted states
    changes = []
    stp = qm.Quasistatic.step

    def touching(self, state):
        pl = self.eq.pairs
        pl.ensure(state.x, state.rad, state.box, state.tilt)
        _, d, s = pl.geometry(state.x, state.rad, state.box, state.tilt)
        t = d < s
        lo = np.minimum(pl.pi[t], pl.pj[t]).astype(np.int64)
        hi = np.maximum(pl.pi[t], pl.pj[t]).astype(np.int64)
        return set(zip(state.ids[lo].tolist(), state.ids[hi].tolist(), strict=True))

    def step(self, dyn, state, *a, **k):
        before = touching(self, state) if self.fx is not None else None
        h = stp(self, dyn, state, *a, **k)
        if before is not None:
            after = touching(self, state)
            changes.append((len(after - before), len(before - after)))
        return h

    qm.Quasistatic.step = step
    sim = Simulation(variant(base, "quasistatic", 1e-3, args.window, qs))
    c0, w0 = time.process_time(), time.perf_counter()
    frames = list(sim.frames())
    done = [f for f in frames if f.kind == "done"][0].data
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    if args.save:
        rows = [f.data for f in frames if f.kind == "series"]
        np.savez(args.save, ids=sim.state.ids, rad=sim.state.rad, r_in=sim.r_in,
                 row=json.dumps(rows[-1], default=float))
    q = done["integrator"]["quasistatic"]
    st = done["stages"][-1]
    print(f"N = {args.n} phi = {args.phi} window {args.window} t*  settings {qs}  "
          f"backend {qm.factor_backend()}")
    print(f"CPU {cpu:.2f} s ({cpu / args.window:.2f} per t*), wall {wall:.2f} s; "
          f"N end {done['n_final']}, stop {done['stop_reason']}")
    if not args.no_timers:
        tot = sum(tm.excl.values())
        for cat, v in tm.excl.most_common():
            print(f"  {cat:<20}{v:8.2f} s {100 * v / cpu:5.1f} %  calls {tm.calls[cat]}")
        print(f"  {'python/other':<20}{cpu - tot:8.2f} s {100 * (cpu - tot) / cpu:5.1f} %")
    acc = [x for x in log if x[3]]
    rej = collections.Counter(x[2] for x in log if not x[3])
    print(f"attempts {len(log)}: accepted {len(acc)} (summary {st['steps_accepted']}), "
          f"rejected {dict(rej)} (summary {st['steps_rejected']}), "
          f"events taken {sum(1 for x in acc if x[5])}")
    fl_acc = sum(x[4] for x in acc)
    fl_rej = sum(x[4] for x in log if not x[3])
    print(f"flow steps in accepted attempts {fl_acc}, in rejected {fl_rej}; summary: "
          + ", ".join(f"{k} {v}" for k, v in q.items()))
    if changes:
        born = np.array([c[0] for c in changes])
        lost = np.array([c[1] for c in changes])
        print(f"contacts per accepted step: born mean {born.mean():.2f} max {born.max()}, "
              f"lost mean {lost.mean():.2f} max {lost.max()}; steps with a change "
              f"{int(((born + lost) > 0).sum())} of {len(changes)}")
    with_flow = [x for x in acc if x[4]]
    rej_flow = [x for x in log if not x[3] and x[4]]
    ratio = np.array([x[1] / qs["tol"] for x in acc if math.isfinite(x[1])]) if acc else [0]
    print(f"accepted steps that followed the flow {len(with_flow)} of {len(acc)}; rejected "
          f"attempts that did {len(rej_flow)} of {len(log) - len(acc)}; accepted err/tol "
          f"median {np.median(ratio):.2f}")
    hs = np.array([x[0] for x in acc]) if acc else np.zeros(1)
    print(f"accepted dt*: median {np.median(hs):.3g}, min {hs.min():.3g}, max {hs.max():.3g}")
    print("RESULT " + json.dumps({"n": done["n_final"], "cpu": cpu, "wall": wall,
                                  "acc": len(acc), "rej": dict(rej), **q}))


if __name__ == "__main__":
    main()
