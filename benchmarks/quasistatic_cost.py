"""Cost per unit t* against epsilon: pc2 at each epsilon beside the quasistatic run, at several
foam sizes, measured in one process, the runs taking turns; writes a CSV and a figure.

For each N of ``--sizes`` one prepared state of the paper protocol (φ = ``--phi``, seed 1;
``--states DIR`` holds ``state<N>.json``, made there if absent) is coarsened over the same
t* window (``--windows``, one per size) by pc2 at every ``--epsilons`` (tol 1e-6, the paper
presets') and by the quasistatic integrator (``--qs`` settings; the defaults when empty).
Every round runs every row once, in turn, after a warm-up of both methods; the figure is the
median over rounds of the process's CPU seconds per t* (steadier than the wall time on a
shared machine). Writes ``--csv`` (columns ``n, method, epsilon, window, cpu_per_t_star,
wall_per_t_star, accepted, rejected, rounds``) and, with ``--figure DIR``, the figure as
``DIR/quasistatic-cost.png`` (and its HTML page and data) through headless Chromium. Run:
``python benchmarks/quasistatic_cost.py --states /tmp/states --csv docs/data/quasistatic_cost.csv
--figure /tmp/fig``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import time
from pathlib import Path

EPSILONS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4)



def timed(scene) -> dict:
    from foamlab.engine.simulation import Simulation

    sim = Simulation(scene)
    c0, w0 = time.process_time(), time.perf_counter()
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    st = done["stages"][-1]
    return {"cpu": time.process_time() - c0, "wall": time.perf_counter() - w0,
            "accepted": st["steps_accepted"], "rejected": st["steps_rejected"]}


def figure_spec(rows: list[dict], qs_label: str) -> dict:
    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e"]
    eps = sorted({r["epsilon"] for r in rows if r["method"] == "pc2"})
    traces = []
    for k, n in enumerate(sorted({r["n"] for r in rows})):
        c = colors[k % len(colors)]
        pc2 = sorted((r for r in rows if r["n"] == n and r["method"] == "pc2"),
                     key=lambda r: r["epsilon"])
        traces.append({"name": f"pc2, N = {n}", "x": [r["epsilon"] for r in pc2],
                       "y": [r["cpu_per_t_star"] for r in pc2], "mode": "lines+markers",
                       "color": c, "group": str(n)})
        q = [r for r in rows if r["n"] == n and r["method"] == "quasistatic"]
        if q and eps:
            traces.append({"name": f"quasistatic, N = {n}", "x": [eps[0], eps[-1]],
                           "y": [q[0]["cpu_per_t_star"]] * 2, "mode": "lines", "dash": "dash",
                           "color": c, "group": str(n)})
    return {"name": "quasistatic_cost",
            "title": "Cost of coarsening per unit t*: pc2 against ε, and the ε → 0 limit",
            "note": f"Process CPU s per t*, median over rounds; quasistatic {qs_label}.",
            "x": {"title": "ε (coarsening rate)", "log": True, "exponentformat": "power"},
            "y": {"title": "CPU s per unit t*", "log": True}, "traces": traces}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="300,1000,3000")
    ap.add_argument("--windows", default="1.0,0.3,0.1", help="t* window per size")
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--epsilons", default=",".join(f"{e:g}" for e in EPSILONS))
    ap.add_argument("--qs", default="", help="integrator.quasistatic field=value,...")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--states", default="", help="folder of prepared states state<N>.json")
    ap.add_argument("--csv", default="")
    ap.add_argument("--figure", default="", help="folder for the figure (PNG, HTML, data)")
    ap.add_argument("--from-csv", default="", help="draw the figure from this CSV (written "
                    "by an earlier run) and measure nothing")
    args = ap.parse_args(argv)
    if args.from_csv:
        with open(args.from_csv) as fh:
            rows = [{**r, "n": int(r["n"]), "cpu_per_t_star": float(r["cpu_per_t_star"]),
                     "epsilon": float(r["epsilon"]) if r["epsilon"] else ""}
                    for r in csv.DictReader(fh)]
        draw(rows, args.qs, args.figure or ".")
        return
    from bench_quasistatic import variant
    from quasistatic_preset import _qs_settings
    from quasistatic_profile import prepared

    from foamlab.engine.quasistatic import factor_backend

    sizes = [int(s) for s in args.sizes.split(",") if s]
    windows = [float(w) for w in args.windows.split(",") if w]
    if len(windows) != len(sizes):
        ap.error("--windows needs one window per size")
    eps = [float(e) for e in args.epsilons.split(",") if e]
    qs = {"tol": 1e-6, "ftol": 1e-8, **_qs_settings(args.qs)}
    bases = {}
    for n in sizes:
        path = os.path.join(args.states, f"state{n}.json") if args.states else ""
        bases[n] = prepared(n, args.phi, 1, path)
    rows = [(n, w, "pc2", e) for n, w in zip(sizes, windows, strict=True) for e in eps]
    rows += [(n, w, "quasistatic", None) for n, w in zip(sizes, windows, strict=True)]
    first = bases[sizes[0]]
    timed(variant(first, "pc2", eps[0], 0.002, {}))  # warm-up: compiled code, caches
    timed(variant(first, "quasistatic", 1e-3, 0.002, qs))
    got: dict = {r: [] for r in rows}
    for _ in range(args.rounds):
        for r in rows:
            n, w, method, e = r
            got[r].append(timed(variant(bases[n], method, e or 1e-3, w, qs)))
    out = []
    for r in rows:
        n, w, method, e = r
        ms = got[r]
        out.append({"n": n, "method": method, "epsilon": e if e is not None else "",
                    "window": w,
                    "cpu_per_t_star": statistics.median(m["cpu"] for m in ms) / w,
                    "wall_per_t_star": statistics.median(m["wall"] for m in ms) / w,
                    "accepted": ms[-1]["accepted"], "rejected": ms[-1]["rejected"],
                    "rounds": len(ms)})
    print(f"phi = {args.phi}, {args.rounds} rounds, quasistatic {qs}, Hessian backend "
          f"{factor_backend()}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')}")
    print("\n| N | window t* | method | ε | CPU s per t* | wall s per t* | accepted | rejected |"
          "\n|---|---|---|---|---|---|---|---|")
    for d in out:
        e = f"{d['epsilon']:g}" if d["epsilon"] != "" else "→ 0"
        print(f"| {d['n']} | {d['window']:g} | {d['method']} | {e} | "
              f"{d['cpu_per_t_star']:.3g} | {d['wall_per_t_star']:.3g} | {d['accepted']} | "
              f"{d['rejected']} |")
    for n in sizes:
        q = next(d for d in out if d["n"] == n and d["method"] == "quasistatic")
        ratios = ", ".join(f"ε = {d['epsilon']:g}: {q['cpu_per_t_star'] / d['cpu_per_t_star']:.2g}×"
                           for d in out if d["n"] == n and d["method"] == "pc2")
        print(f"N = {n}: quasistatic against pc2 at {ratios}")
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(out[0]))
            w.writeheader()
            w.writerows(out)
    if args.figure:
        draw(out, ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in qs.items()), args.figure)


def draw(rows: list[dict], label: str, folder: str) -> None:
    from foamlab.studies.reproduce.figures import render

    res = render([figure_spec(rows, label or "defaults")], Path(folder))
    print(f"figure: {res['png'] or res['png_note']} in {folder}")


if __name__ == "__main__":
    main()
