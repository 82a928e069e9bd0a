"""One state, every method: from a state saved by ``quasistatic_epsilon.py --states`` (relaxed
at frozen radii first, so that every run starts at the same minimum), coarsen ``--window`` t*
quasistatically and with pc2 at each epsilon (docs/accuracy.md "The quasistatic limit near
jamming"). Prints and writes (``--out``) per run: N at each quarter of the window, and for the
bubbles that are small (R < 0.3 <R_in>) rattlers (no contact) at the start, how many were removed
and their mean radius change. Run:
``python benchmarks/quasistatic_restart.py --states DIR --phi 0.9 --run pc2_0.0001 --at 3``.
"""

from __future__ import annotations

import argparse
import csv
import time

import numpy as np


def main(argv=None) -> None:
    from foamlab.engine.neighbors import PairList
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--states", required=True)
    ap.add_argument("--phi", default="0.9")
    ap.add_argument("--run", default="pc2_0.0001", help="the saved run to start from")
    ap.add_argument("--at", type=float, default=3.0, help="its row nearest this t*")
    ap.add_argument("--window", type=float, default=1.0)
    ap.add_argument("--methods", default="quasistatic,1e-3,1e-4,1e-4@1e-8,3e-5,1e-5",
                    help="quasistatic or epsilon[@pc2 tol]")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    z = np.load(f"{args.states}/phi{float(args.phi):g}_{args.run}.npz", allow_pickle=True)
    t = np.array(z["t_star"])
    k = int(np.argmin(abs(t - args.at)))
    x, rad = np.array(z["x"][k], float), np.array(z["rad"][k], float)
    box, r0 = np.array(z["box"], float), float(z["r_in"])
    r_in = float(rad.mean())  # the new scene's <R_in>; r_min keeps the original removal radius

    def scene(method):
        tol, eps = 1e-6, 1e-3
        if method != "quasistatic":
            e, _, tl = method.partition("@")
            eps, tol = float(e), float(tl or 1e-6)
        stage = {"effects": ["elastic", "gas_film"], "until": {"t_star": args.window}}
        if method == "quasistatic":
            stage["integrator"] = {"method": "quasistatic"}
        return load_scene({
            "initial": {"box": box.tolist(), "positions": (x % box).tolist(),
                        "radii": rad.tolist()},
            "physics": {"epsilon": eps, "r_min": 0.1 * r0 / r_in},
            "integrator": {"method": "pc2", "tol": tol},
            "stages": [{"effects": ["elastic"],
                        "until": {"relaxed": {"rtol": 1e-9, "window": 100}}}, stage],
            "output": {"series_dt_star": args.window / 4, "snapshots": 0}})

    out = []
    for m in args.methods.split(","):
        sim = Simulation(scene(m))
        t0 = time.perf_counter()
        rows, first = [], None
        for fr in sim.frames():
            if fr.kind == "series":
                rows.append(fr.data["row"])
                if first is None and fr.data["row"]["t_star"] == 0.0:
                    st = sim.state
                    first = (st.x.copy(), st.rad.copy(), st.ids.copy())
        fx, fr_, fid = first
        pl = PairList(0.3 * r_in)
        pl.ensure(fx, fr_, box, 0.0)
        _, d, s = pl.geometry(fx, fr_, box, 0.0)
        touch = d < s
        nc = (np.bincount(pl.pi[touch], minlength=len(fr_))
              + np.bincount(pl.pj[touch], minlength=len(fr_)))
        sel = np.where((nc == 0) & (fr_ < 0.3 * r0))[0]
        end = dict(zip(sim.state.ids.tolist(), sim.state.rad.tolist(), strict=True))
        dr = [(end.get(int(fid[i]), 0.0) - fr_[i]) / r0 for i in sel]
        gone = sum(1 for i in sel if int(fid[i]) not in end)
        ns = [r["N"] for r in rows if r["t_star"] > 0 or r is rows[-1]]
        rec = {"method": m, "wall_s": f"{time.perf_counter() - t0:.1f}",
               "N_start": rows[0]["N"], "N_quarters": " ".join(map(str, ns)),
               "small_rattlers": len(sel), "small_rattlers_removed": gone,
               "small_rattlers_mean_dR_over_R_in": f"{np.mean(dr):.4f}"}
        out.append(rec)
        print(rec, flush=True)
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(out[0]))
            w.writeheader()
            w.writerows(out)


if __name__ == "__main__":
    main()
