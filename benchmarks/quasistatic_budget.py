"""The quasistatic cost goals by count: what one rearrangement may cost, and what it costs.

From one prepared paper state (``--state``, as ``quasistatic_preset.py``; φ = 0.90,
N = 3000 by default), in one process after a warm-up of each method:

- explicit pc2 at each ``--epsilons`` over ``--pc2-window`` t*: CPU s per t*;
- the quasistatic run over ``--window`` and over ``--long`` t* (``--qs`` settings). The
  difference of the two is the steady part, without the first equilibration of the prepared
  state. Counted there: gas-step attempts, gradient flows (each one a minimum that
  disappeared: a rearrangement), their flow steps, the whole-Hessian factorisations and
  their CPU time (timed around the backend's ``factor``).

Then the goals as budgets: "quasistatic ≤ 1/3 of pc2 at ε = 1e-3" and "≥ 10× faster than
pc2 at ε = 1e-4" each allow a CPU time per t*. Spread over the run's rearrangements (or over
its gas-step attempts, each of which equilibrates at least once), that is the time one may
take, to compare with one factorisation of the whole Hessian. Prints a table; ``--json``
writes the figures. Run:
``python benchmarks/quasistatic_budget.py --state /tmp/preset3000.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time


class FactorClock:
    """CPU time and count of the backends' numerical factorisations."""

    def __init__(self):
        self.cpu = 0.0
        self.calls = 0
        from foamlab.engine.rheology.direct import SymmetricFactor
        from foamlab.engine.sparse_cholesky import CholeskyPattern

        for cls in (SymmetricFactor, CholeskyPattern):
            self._wrap(cls)

    def _wrap(self, cls):
        fn = cls.factor
        clock = self

        def factor(*a, **k):
            t0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                clock.cpu += time.process_time() - t0
                clock.calls += 1

        cls.factor = factor


def run_window(base, method, eps, window, qs, clock):
    from bench_quasistatic import variant

    from foamlab.engine.simulation import Simulation

    sim = Simulation(variant(base, method, eps, window, qs))
    f0, n0 = clock.cpu, clock.calls
    c0 = time.process_time()
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    cpu = time.process_time() - c0
    st = done["stages"][-1]
    out = {"method": method, "window": window, "cpu": cpu, "n_end": done["n_final"],
           "accepted": st["steps_accepted"], "rejected": st["steps_rejected"],
           "factor_cpu": clock.cpu - f0, "factor_calls": clock.calls - n0}
    if method == "quasistatic":
        q = done["integrator"]["quasistatic"]
        out.update(flows=q["flows"], flow_steps=q["flow_steps"],
                   factorizations=q["factorizations"], relaxations=q["relaxations"])
    else:
        out["epsilon"] = eps
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--state", default="", help="prepared scene (JSON; made if absent)")
    ap.add_argument("--epsilons", default="1e-3,1e-4")
    ap.add_argument("--pc2-window", type=float, default=1.0,
                    help="t* of each pc2 run (its first t* costs more per t* than its first 0.2)")
    ap.add_argument("--window", type=float, default=0.05)
    ap.add_argument("--long", type=float, default=0.15)
    ap.add_argument("--qs", default="tol=1e-3,dt_star_event=1e-2",
                    help="integrator.quasistatic field=value,... (the fifth round's loosest)")
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    from quasistatic_preset import _qs_settings
    from quasistatic_profile import prepared

    from foamlab.engine import quasistatic as qm

    base = prepared(args.n, args.phi, 1, args.state)
    qs = {"tol": 1e-6, "ftol": 1e-8, **_qs_settings(args.qs)}
    clock = FactorClock()
    epsilons = [float(e) for e in args.epsilons.split(",") if e]
    run_window(base, "pc2", epsilons[0], 0.002, {}, clock)  # warm-up: compiled code, caches
    run_window(base, "quasistatic", 1e-3, 0.002, qs, clock)
    pc2 = {e: run_window(base, "pc2", e, args.pc2_window, {}, clock) for e in epsilons}
    short = run_window(base, "quasistatic", 1e-3, args.window, qs, clock)
    long_ = run_window(base, "quasistatic", 1e-3, args.long, qs, clock)
    span = args.long - args.window
    steady = {k: long_[k] - short[k] for k in ("cpu", "flows", "flow_steps", "factorizations",
                                               "accepted", "rejected", "factor_cpu",
                                               "factor_calls", "relaxations")}
    per_t = {k: v / span for k, v in steady.items()}
    ms_factor = 1e3 * steady["factor_cpu"] / max(steady["factor_calls"], 1)
    attempts = per_t["accepted"] + per_t["rejected"]
    print(f"N = {args.n}, phi = {args.phi}, backend {qm.factor_backend()}, settings {qs}")
    print("\n| run | window t* | CPU s | CPU s per t* |\n|---|---|---|---|")
    for e, r in pc2.items():
        print(f"| pc2, eps = {e:g} | {r['window']:g} | {r['cpu']:.2f} | "
              f"{r['cpu'] / r['window']:.2f} |")
    for r in (short, long_):
        print(f"| quasistatic | {r['window']:g} | {r['cpu']:.2f} | "
              f"{r['cpu'] / r['window']:.1f} |")
    print(f"| quasistatic, steady part ({args.window:g} to {args.long:g}) | {span:g} | "
          f"{steady['cpu']:.2f} | {per_t['cpu']:.1f} |")
    print(f"\nsteady part per t*: {per_t['flows']:.0f} flows (rearrangements), "
          f"{per_t['flow_steps']:.0f} flow steps, {per_t['factorizations']:.0f} "
          f"factorisations ({steady['factorizations'] / max(steady['flows'], 1):.1f} a flow), "
          f"{attempts:.0f} gas-step attempts; one factorisation {ms_factor:.1f} ms CPU "
          f"({100 * steady['factor_cpu'] / steady['cpu']:.0f} % of the CPU)")
    goals = []
    if 1e-3 in pc2:
        goals.append(("<= 1/3 of pc2 at eps = 1e-3", pc2[1e-3]["cpu"] / pc2[1e-3]["window"] / 3))
    if 1e-4 in pc2:
        goals.append((">= 10x faster than pc2 at eps = 1e-4",
                      pc2[1e-4]["cpu"] / pc2[1e-4]["window"] / 10))
    print("\n| goal | allowed CPU s per t* | now | per rearrangement: allowed ms "
          "| per gas-step attempt: allowed ms | one factorisation, ms |\n|---|---|---|---|---|---|")
    budget = []
    for name, allowed in goals:
        per_re = 1e3 * allowed / max(per_t["flows"], 1e-12)
        per_att = 1e3 * allowed / max(attempts, 1e-12)
        budget.append({"goal": name, "allowed_cpu_per_t_star": allowed,
                       "ms_per_rearrangement": per_re, "ms_per_attempt": per_att})
        print(f"| {name} | {allowed:.2f} | {per_t['cpu']:.1f} ({per_t['cpu'] / allowed:.0f}x) "
              f"| {per_re:.1f} | {per_att:.1f} | {ms_factor:.1f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"pc2": list(pc2.values()), "quasistatic": [short, long_],
                       "steady_per_t_star": per_t, "ms_per_factorisation": ms_factor,
                       "budgets": budget, "backend": qm.factor_backend(),
                       "threads": os.environ.get("OMP_NUM_THREADS", "")}, fh, indent=1)


if __name__ == "__main__":
    main()
