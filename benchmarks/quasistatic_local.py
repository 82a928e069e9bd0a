"""Local relaxation against the flow of the whole foam (``integrator.quasistatic.local_hops``;
docs/benchmarks.md "Quasistatic, sixth round").

The paper protocol at phi = 0.90, seed 1, one prepared state (``bench_quasistatic.prepared``);
every row coarsens the same window from it, in one process, the rows interleaved and repeated
``--rounds`` times. First a tight reference with the flow of the whole foam (tol 1e-8,
dt_star_event 1e-5); each row's error is the largest difference over the series rows from it
(<R> in <R_in>, N, z; rows interpolated onto the reference's t*). CPU seconds (process time)
per t*. ``polish`` is ``local_hops = 2`` with the local flow used only after a Newton
continuation that ran out of iterations (``Equilibrium.LOCAL_SADDLES = False``: an internal
switch, for this measurement). ``--local-attrs`` sets other class attributes of
``Equilibrium`` for the ``local`` row (the variants of that section's second table, e.g.
``'{"LOCAL_ROUNDS": 1}'``), ``--hops`` its ``local_hops``; ``--tols defaults`` and ``--no-ref``
skip the loose rows and the reference.
Run: ``python benchmarks/quasistatic_local.py --n 300 --window 1.0 --rounds 2``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_quasistatic import prepared, variant  # noqa: E402

ROWS = {  # name: (quasistatic fields, Equilibrium class attributes)
    "global": ({}, {}),
    "local": ({"local_hops": 2}, {}),
    "polish": ({"local_hops": 2}, {"LOCAL_SADDLES": False}),
}
TOLS = {"defaults": {"tol": 1e-6, "dt_star_event": 1e-4},
        "loose": {"tol": 1e-3, "dt_star_event": 1e-2}}


def run(base, window, qs, attrs):
    from foamlab.engine import quasistatic as qm
    from foamlab.engine.simulation import Simulation

    saved = {k: getattr(qm.Equilibrium, k) for k in attrs}
    for k, v in attrs.items():
        setattr(qm.Equilibrium, k, v)
    try:
        sim = Simulation(variant(base, "quasistatic", None, window, {"ftol": 1e-8, **qs}))
        rows, done = [], None
        c0 = time.process_time()
        for f in sim.frames():
            if f.kind == "series":
                rows.append(f.data["row"])
            elif f.kind == "done":
                done = f.data
        cpu = time.process_time() - c0
    finally:
        for k, v in saved.items():
            setattr(qm.Equilibrium, k, v)
    ser = {k: np.array([r[k] for r in rows]) for k in ("t_star", "N", "mean_R_over_R_in", "z")}
    return cpu, done, ser


def errors(ser, ref):
    n = int(np.sum(ref["t_star"] <= ser["t_star"][-1] + 1e-9))
    tt = ref["t_star"][:n]
    return {k: float(np.max(np.abs(np.interp(tt, ser["t_star"], ser[c]) - ref[c][:n])))
            for k, c in (("R", "mean_R_over_R_in"), ("N", "N"), ("z", "z"))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--window", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--rows", default="global,local,polish")
    ap.add_argument("--tols", default="defaults,loose")
    ap.add_argument("--json", default="")
    ap.add_argument("--local-attrs", default="{}")
    ap.add_argument("--hops", type=int, default=2)
    ap.add_argument("--no-ref", action="store_true")
    args = ap.parse_args(argv)
    ROWS["local"] = ({"local_hops": args.hops}, json.loads(args.local_attrs))
    base = prepared(args.n, 0.9, 1)
    run(base, 0.01, {"local_hops": 2}, {})  # compile
    ref = None
    if not args.no_ref:
        cpu, _, ref = run(base, args.window, {"tol": 1e-8, "dt_star_event": 1e-5}, {})
        print(f"reference (global flow, tol 1e-8, event 1e-5): {cpu:.1f} CPU s", flush=True)
    out = []
    for rnd in range(args.rounds):
        for tname in args.tols.split(","):
            for name in args.rows.split(","):
                qs, attrs = ROWS[name]
                cpu, done, ser = run(base, args.window, {**TOLS[tname], **qs}, attrs)
                q = done["integrator"]["quasistatic"]
                st = done["stages"][-1]
                err = errors(ser, ref) if ref is not None else {"R": np.nan, "N": np.nan,
                                                                "z": np.nan}
                rec = {"round": rnd, "tols": tname, "row": name, "cpu_per_tstar":
                       cpu / args.window, "err": err, "steps":
                       st["steps_accepted"], "rejected": st["steps_rejected"],
                       "stop": done["stop_reason"], **{k: q.get(k) for k in (
                           "flows", "flow_steps", "factorizations", "local_flows",
                           "local_fallbacks")}}
                out.append(rec)
                e = rec["err"]
                print(f"r{rnd} {tname:8s} {name:6s} CPU/t* {rec['cpu_per_tstar']:6.2f}  "
                      f"<R> err {e['R']:.1e} N {e['N']:.0f} z {e['z']:.3f}  steps "
                      f"{rec['steps']} ({rec['rejected']})  flows {rec['flows']}, "
                      f"{rec['flow_steps']}  fact {rec['factorizations']}  local "
                      f"{rec['local_flows']} fallbacks {rec['local_fallbacks']}  "
                      f"{rec['stop']}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
