"""The phi = 0.90 paper preset (2D, N = 3000, coarsened to N < 300) explicit and quasistatic,
side by side from one prepared state (docs/benchmarks.md "Quasistatic, the paper preset
measured").

The preset is prepared once (compress, relax with pc2; G* probes off, as in the other
quasistatic benchmarks). Then each run coarsens from that state to the preset's end (N < 300
or t* = 1000): pc2 at each ``--epsilons`` (tol 1e-6, the preset's) and the quasistatic run
with the given ``--qs`` settings (``field=value,...``; the defaults when empty; repeat the
flag for several). Each run is its own process, one after the other, so that one run's
compiled code or memory does not count in another's time. Prints CPU and wall seconds, the t*
reached, the steps, and for the quasistatic runs the flows and factorisations; writes the
series of every run (t*, N, <R>/<R_in>, z) to ``--out`` as CSV. Run:
``python benchmarks/quasistatic_preset.py --state /tmp/preset.json
--qs tol=1e-3,dt_star_event=1e-2``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _qs_settings(text: str) -> dict:
    out = {}
    for kv in filter(None, text.split(",")):
        k, v = kv.split("=", 1)
        out[k.strip()] = json.loads(v)
    return out


def child(args) -> None:
    from bench_quasistatic import variant
    from quasistatic_profile import prepared

    from foamlab.engine.simulation import Simulation

    base = prepared(args.n, args.phi, 1, args.state)
    if args.child == "pc2":
        scene = variant(base, "pc2", args.epsilon, 1.0, {})
    else:
        scene = variant(base, "quasistatic", 1e-3, 1.0, _qs_settings(args.qs_one))
    d = scene.model_dump()
    d["stages"][0]["until"] = {"n_below": max(args.n // 10, 1), "t_star": 1000}
    from foamlab.scene import load_scene

    sim = Simulation(load_scene(d))
    c0, w0 = time.process_time(), time.perf_counter()
    rows, done = [], None
    live = open(args.live, "a") if args.live else None  # noqa: SIM115 (kept open: rows)
    for f in sim.frames():
        if f.kind == "series":
            r = f.data["row"]
            rows.append([r["t_star"], r["N"], r["mean_R_over_R_in"], r["z"]])
            if live is not None:  # every row as it comes, with the CPU time so far
                live.write(f"{args.child},{args.epsilon if args.child == 'pc2' else ''},"
                           f"\"{args.qs_one}\",{time.process_time() - c0:.3f},"
                           + ",".join(f"{v:.9g}" for v in rows[-1]) + "\n")
                live.flush()
        elif f.kind == "done":
            done = f.data
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    st = done["stages"][-1]
    res = {"cpu": cpu, "wall": wall, "n_final": done["n_final"], "t_star": rows[-1][0],
           "stop": done["stop_reason"], "acc": st["steps_accepted"],
           "rej": st["steps_rejected"], "rows": rows}
    q = (done.get("integrator") or {}).get("quasistatic")
    if q:
        res["qs"] = q
    print("RESULT " + json.dumps(res))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--state", required=True, help="prepared scene (JSON; made if absent)")
    ap.add_argument("--epsilons", default="1e-3", help="pc2 runs (comma list; empty: none)")
    ap.add_argument("--qs", action="append", default=None,
                    help="quasistatic settings field=value,... (repeatable; '' = defaults)")
    ap.add_argument("--out", default="", help="CSV of every run's series")
    ap.add_argument("--live", default="", help="append every run's rows here as they come "
                    "(method, epsilon, settings, CPU s so far, t*, N, <R>/<R_in>, z)")
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    ap.add_argument("--epsilon", type=float, default=1e-3, help=argparse.SUPPRESS)
    ap.add_argument("--qs-one", default="", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return
    from quasistatic_profile import prepared

    prepared(args.n, args.phi, 1, args.state)  # once, before any timed run
    runs = [("pc2", f"{float(e):g}", "") for e in filter(None, args.epsilons.split(","))]
    runs += [("quasistatic", "", q) for q in (args.qs if args.qs is not None else [""])]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([HERE] + [p for p in env.get("PYTHONPATH", "")
                                                  .split(os.pathsep) if p])
    table = []
    for method, eps, qs in runs:
        cmd = [sys.executable, os.path.abspath(__file__), "--n", str(args.n), "--phi",
               str(args.phi), "--state", args.state, "--child", method,
               "--epsilon", eps or "1e-3", "--qs-one", qs, "--live", args.live]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        res = json.loads([ln for ln in out.splitlines() if ln.startswith("RESULT ")][-1][7:])
        table.append((method, eps, qs, res))
        extra = "".join(f", {k} {v}" for k, v in res.get("qs", {}).items())
        print(f"{method:12s} eps={eps or '->0':6s} {qs or 'defaults':32s} "
              f"CPU {res['cpu']:8.1f} s  wall {res['wall']:8.1f} s  to t*={res['t_star']:.2f} "
              f"N={res['n_final']} ({res['stop']})  steps {res['acc']} "
              f"({res['rej']} rejected){extra}",
              flush=True)
    if args.out:
        with open(args.out, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["method", "epsilon", "settings", "t_star", "N", "mean_R_over_R_in", "z"])
            for method, eps, qs, res in table:
                for r in res["rows"]:
                    w.writerow([method, eps, qs, *r])
    pc2 = [r for m, _, _, r in table if m == "pc2"]
    for method, _, qs, res in table:
        if method == "quasistatic" and pc2:
            print(f"quasistatic {qs or 'defaults'}: {res['cpu'] / pc2[0]['cpu']:.2f}x the CPU "
                  f"time of the first pc2 run")


if __name__ == "__main__":
    main()
