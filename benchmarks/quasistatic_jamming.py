"""z(t*) and <R>(t*) near jamming: the quasistatic limit beside explicit pc2 at epsilon = 1e-3
(docs/accuracy.md "The quasistatic limit near jamming").

For each phi the paper's protocol (2D, radii mean 0.006 cv 0.21) at reduced N is prepared once
(compress, relax with pc2); both methods coarsen from that state to ``--t-star`` (or N below
``--n-min``). Writes one CSV row per series row: phi, method, t_star, N, mean_R_over_R_in, z,
rattler_fraction, and the run's wall time to a second CSV. ``--qs field=value,...`` sets the
quasistatic run's parameters (e.g. ``tol=1e-3,dt_star_event=1e-2``); ``--seeds 1,2,3`` adds a
``seed`` column and runs each phi with each seed; ``--tag`` names the files. Run:
``python benchmarks/quasistatic_jamming.py --n 300 --t-star 30 --out docs/data``.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import time


def runs(n: int, phi: float, t_star: float, n_min: int, seed: int, qs: dict | None = None):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene
    from foamlab.scene.presets import paper_scene
    from foamlab.studies.accuracy.study import prepare_study_scene

    sc = paper_scene(phi, n=n, seed=seed)
    sc["probes"] = {}
    sc["output"] = {"series_dt_star": 0.5, "snapshots": 0}
    sc["stages"][-1]["until"] = {"t_star": t_star, "n_below": n_min}
    base, _ = prepare_study_scene(sc)
    for method in ("pc2", "quasistatic"):
        d = base.model_dump()
        if method == "quasistatic":
            d["stages"][0]["integrator"] = {"method": "quasistatic"}
            d["integrator"]["quasistatic"].update(qs or {})
        sim = Simulation(load_scene(d))
        t0 = time.perf_counter()
        rows, done = [], None
        for fr in sim.frames():
            if fr.kind == "series":
                rows.append(fr.data["row"])
            elif fr.kind == "done":
                done = fr.data
        yield method, rows, time.perf_counter() - t0, done


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--phis", default="0.87,0.875,0.88")
    ap.add_argument("--t-star", type=float, default=30.0)
    ap.add_argument("--n-min", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seeds", default="", help="comma list (overrides --seed; adds a column)")
    ap.add_argument("--qs", default="", help="quasistatic parameters field=value,...")
    ap.add_argument("--tag", default="", help="suffix of the file names")
    ap.add_argument("--out", default="docs/data")
    args = ap.parse_args(argv)
    qs = {}
    for kv in filter(None, args.qs.split(",")):
        k, v = kv.split("=", 1)
        qs[k.strip()] = json.loads(v)
    seeds = [int(x) for x in args.seeds.split(",") if x] or [args.seed]
    seed_col = bool(args.seeds)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    series = out / f"quasistatic_jamming_n{args.n}{args.tag}.csv"
    costs = out / f"quasistatic_jamming_n{args.n}{args.tag}_runs.csv"
    with series.open("w", newline="") as fs, costs.open("w", newline="") as fc:
        ws, wc = csv.writer(fs), csv.writer(fc)
        lead = ["seed"] if seed_col else []
        ws.writerow([*lead, "phi", "method", "t_star", "N", "mean_R_over_R_in", "z",
                     "rattler_fraction"])
        wc.writerow([*lead, "phi", "method", "wall_s", "t_star_end", "n_final",
                     "stop_reason"])
        cases = [(phi, seed) for phi in (float(p) for p in args.phis.split(",") if p)
                 for seed in seeds]
        for phi, seed in cases:
            key = [seed] if seed_col else []
            for method, rows, wall, done in runs(args.n, phi, args.t_star, args.n_min,
                                                 seed, qs):
                for r in rows:
                    ws.writerow([*key, phi, method, f"{r['t_star']:.6g}", r["N"],
                                 f"{r['mean_R_over_R_in']:.8g}", f"{r['z']:.6g}",
                                 f"{r['rattler_fraction']:.6g}"])
                t_end = rows[-1]["t_star"] if rows else float("nan")
                wc.writerow([*key, phi, method, f"{wall:.1f}", f"{t_end:.6g}",
                             done["n_final"], done["stop_reason"]])
                fs.flush()
                fc.flush()
                print(f"phi {phi} seed {seed} {method}: {wall:.1f} s, t* {t_end}, "
                      f"N {done['n_final']}, {done['stop_reason']}", flush=True)


if __name__ == "__main__":
    main()
