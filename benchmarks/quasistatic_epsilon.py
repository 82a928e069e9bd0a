"""The epsilon -> 0 limit of coarsening near jamming: explicit pc2 at falling epsilon beside the
quasistatic run, from one prepared state (docs/accuracy.md "The quasistatic limit near jamming").

For each phi the paper's protocol (2D, radii mean 0.006 cv 0.21) at reduced N is prepared once
(compress, relax with pc2); each method coarsens from that state to ``--t-star``. Writes
``quasistatic_epsilon_n{N}.csv`` (phi, method, epsilon, t_star, N, mean_R_over_R_in, z,
r_min_over_R_in: the smallest radius / <R_in>; a row every ``--csv-every`` t*) and, with
``--states DIR``, every series row's positions, radii and ids to
``DIR/phi{phi}_{method}.npz`` (for following single bubbles). Run:
``python benchmarks/quasistatic_epsilon.py --n 300 --phis 0.9,0.88 --t-star 10 --out docs/data``.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import time

import numpy as np


def prepared(n: int, phi: float, seed: int, t_star: float, dt_row: float):
    from foamlab.scene.presets import paper_scene
    from foamlab.studies.accuracy.study import prepare_study_scene

    sc = paper_scene(phi, n=n, seed=seed)
    sc["probes"] = {}
    sc["output"] = {"series_dt_star": dt_row, "snapshots": 0}
    sc["stages"][-1]["until"] = {"t_star": t_star}
    base, _ = prepare_study_scene(sc)
    return base


def run(base, method: str, epsilon: float | None):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    d = base.model_dump()
    if method == "quasistatic":
        d["stages"][0]["integrator"] = {"method": "quasistatic"}
    else:
        d["physics"]["epsilon"] = epsilon
    sim = Simulation(load_scene(d))
    t0 = time.perf_counter()
    rows, states = [], []
    r_in = sim.consts.r_in
    for fr in sim.frames():
        if fr.kind == "series":
            st = sim.state
            rows.append(dict(fr.data["row"], r_min_over_R_in=float(st.rad.min() / r_in)))
            states.append((fr.data["row"]["t_star"], st.x.copy(), st.rad.copy(),
                           st.ids.copy()))
    return rows, states, time.perf_counter() - t0, sim


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--phis", default="0.9,0.88")
    ap.add_argument("--epsilons", default="1e-3,3e-4,1e-4,3e-5")
    ap.add_argument("--quasistatic", type=int, default=1, help="1: add the quasistatic run")
    ap.add_argument("--t-star", type=float, default=10.0)
    ap.add_argument("--dt-row", type=float, default=0.1, help="series (and states) spacing, t*")
    ap.add_argument("--csv-every", type=float, default=0.5, help="CSV rows every this t*")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="docs/data")
    ap.add_argument("--tag", default="")
    ap.add_argument("--states", default="", help="folder for per-row states (npz)")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"quasistatic_epsilon_n{args.n}{args.tag}.csv"
    methods = [("pc2", float(e)) for e in args.epsilons.split(",") if e]
    if args.quasistatic:
        methods.append(("quasistatic", None))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["phi", "method", "epsilon", "t_star", "N", "mean_R_over_R_in", "z",
                    "r_min_over_R_in"])
        for phi in (float(p) for p in args.phis.split(",") if p):
            base = prepared(args.n, phi, args.seed, args.t_star, args.dt_row)
            for method, eps in methods:
                rows, states, wall, sim = run(base, method, eps)
                for r in rows:
                    q = r["t_star"] / args.csv_every
                    if abs(q - round(q)) > 0.02 and r is not rows[-1]:
                        continue
                    w.writerow([phi, method, "" if eps is None else f"{eps:g}",
                                f"{r['t_star']:.6g}", r["N"], f"{r['mean_R_over_R_in']:.8g}",
                                f"{r['z']:.6g}", f"{r['r_min_over_R_in']:.6g}"])
                f.flush()
                if args.states:
                    sd = pathlib.Path(args.states)
                    sd.mkdir(parents=True, exist_ok=True)
                    name = method if eps is None else f"{method}_{eps:g}"
                    np.savez_compressed(
                        sd / f"phi{phi:g}_{name}.npz", t_star=[s[0] for s in states],
                        x=np.array([s[1] for s in states], dtype=object),
                        rad=np.array([s[2] for s in states], dtype=object),
                        ids=np.array([s[3] for s in states], dtype=object),
                        box=sim.state.box, r_in=sim.consts.r_in)
                print(f"phi {phi} {method} {eps}: {wall:.1f} s, t* {rows[-1]['t_star']:.3g}, "
                      f"N {rows[-1]['N']}", flush=True)


if __name__ == "__main__":
    main()
