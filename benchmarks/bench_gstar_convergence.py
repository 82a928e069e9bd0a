"""Convergence of the G* probes' relaxation on the paper's protocol (docs/model.md §3, §4):
the old relaxation (FIRE only, to 1e-10 F0 or 200 000 steps) against
:func:`foamlab.engine.relax.relax_to_minimum` (FIRE, Newton, saddle check and push-off), on the
SAME states.

States: the ``paper`` preset (2D, eps = 1e-3, <R_in> = 0.006, cv 0.21) at each phi, coarsened
from the relaxed packing; the run's own probe hook hands over copies of the states at the
requested ages t* (the run itself is not changed). For each state and each relaxation: share
converged (largest force below 1e-10 F0 and, for the new one, a stable minimum), the count of
G0 < 0, the count of spurious tau_r (a crossing reported where G0 <= 0 or the relaxation did not
converge: what the old records gave), and the wall time of the relaxation.

    .venv/bin/python benchmarks/bench_gstar_convergence.py              # N = 3000
    .venv/bin/python benchmarks/bench_gstar_convergence.py --n 1000 --phi 0.87 0.9
"""

from __future__ import annotations

import argparse
import pickle
import platform
import sys
import time
from pathlib import Path

import numpy as np

try:
    import foamlab
except ImportError:  # running from a source checkout that is not installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "backend"))
    import foamlab
import foamlab.engine.simulation as simulation
from foamlab.engine.minimize import fire_relax
from foamlab.engine.relax import relax_to_minimum
from foamlab.engine.rheology import crossing_time, gstar_spectrum
from foamlab.scene.presets import paper_scene

OMEGA = np.logspace(-5, 1, 40)
FTOL = 1e-10


def paper_states(phi, n, ages, seed=1):
    """``[(t*_target, state copy, f0)]`` of the paper protocol at ``phi``."""
    sc = paper_scene(phi, n=n, seed=seed)
    sc["probes"]["gstar"]["at_t_star"] = list(ages)
    sc["output"] = {"series_dt_star": 1.0, "snapshots": 0}
    sc["stages"][2]["until"] = {"n_below": max(n // 10, 1), "t_star": max(ages) + 0.01}
    got = []
    original = simulation.gstar_probe

    def capture(state, probe, consts, t_star, target):
        got.append((float(target), state.copy(), consts.f0))
        return {"t": float(state.t), "t_star": float(t_star)}

    simulation.gstar_probe = capture
    try:
        foamlab.run(sc)
    finally:
        simulation.gstar_probe = original
    return got


def evaluate(state, f0, new):
    st = state.copy()
    t0 = time.perf_counter()
    if new:
        rep = relax_to_minimum(st.x, st.rad, st.box, f0, ftol=FTOL, tilt=st.tilt)
        converged, fmax = rep.converged, rep.max_force
        steps = f"{rep.fire_steps}+{rep.newton_steps}N+{rep.pushes}P"
        lam = rep.min_eigenvalue
    else:
        s, fmax, _ = fire_relax(st.x, st.rad, st.box, f0, ftol=FTOL, tilt=st.tilt)
        converged, steps, lam = fmax < FTOL, str(s), None
    wall = time.perf_counter() - t0
    spec = gstar_spectrum(st.x, st.rad, st.box, f0=f0, omega=OMEGA, tilt=st.tilt)
    raw_tau = crossing_time(spec.omega, spec.g_prime, spec.g_double_prime)
    tau = spec.tau_r if (new and converged) else (raw_tau if not new else None)
    spurious = tau is not None and (spec.g0 <= 0 or not converged)
    return {"converged": converged, "fmax": fmax, "steps": steps, "lam": lam, "g0": spec.g0,
            "g_aff": spec.g_aff, "tau": tau, "spurious": spurious, "wall": wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--phi", type=float, nargs="+", default=[0.87, 0.875, 0.88, 0.90])
    ap.add_argument("--ages", type=float, nargs="+", default=[1, 3, 10, 30])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--states", type=Path, default=None,
                    help="cache of the states (pickle): read if it exists, else written")
    ap.add_argument("--only-states", action="store_true", help="make (and cache) the states")
    args = ap.parse_args(argv)
    cache = {}
    if args.states is not None and args.states.exists():
        cache = pickle.loads(args.states.read_bytes())
    print(f"# {platform.processor() or platform.machine()}, N = {args.n}, "
          f"{time.strftime('%Y-%m-%d')}", flush=True)
    tot = {k: {"n": 0, "conv": 0, "neg": 0, "negconv": 0, "spur": 0, "wall": 0.0}
           for k in ("old", "new")}
    print("| φ | t* | N | old: steps, max F/F0, G0/G_aff, τr, s | new: steps, max F/F0, "
          "λmin/k, G0/G_aff, τr, s |", flush=True)
    print("|---|---|---|---|---|", flush=True)
    for phi in args.phi:
        t0 = time.perf_counter()
        key = (phi, args.n, tuple(args.ages), args.seed)
        if key not in cache:
            cache[key] = paper_states(phi, args.n, args.ages, seed=args.seed)
            if args.states is not None:
                args.states.write_bytes(pickle.dumps(cache))
        states = cache[key]
        print(f"# phi {phi}: states in {time.perf_counter() - t0:.0f} s", flush=True)
        if args.only_states:
            continue
        for target, st, f0 in states:
            cells = []
            for key in ("old", "new"):
                r = evaluate(st, f0, key == "new")
                t = tot[key]
                t["n"] += 1
                t["conv"] += r["converged"]
                t["neg"] += r["g0"] < 0
                t["negconv"] += bool(r["g0"] < 0 and r["converged"])
                t["spur"] += r["spurious"]
                t["wall"] += r["wall"]
                lam = "" if r["lam"] is None else f"{r['lam']:.2g}, "
                tau = "null" if r["tau"] is None else f"{r['tau']:.3g}"
                cells.append(f"{r['steps']}, {r['fmax']:.1e}{'' if r['converged'] else ' ✗'}, "
                             f"{lam}{r['g0'] / r['g_aff']:.2g}, {tau}, {r['wall']:.1f}")
            print(f"| {phi} | {target:g} | {st.n} | {cells[0]} | {cells[1]} |", flush=True)
    print()
    print("| relaxation | probes | converged | G0 < 0 (of them converged) | spurious τr | "
          "relaxation wall s |")
    print("|---|---|---|---|---|---|")
    for key, label in (("old", "FIRE only (before)"), ("new", "relax_to_minimum (after)")):
        t = tot[key]
        print(f"| {label} | {t['n']} | {t['conv']}/{t['n']} | {t['neg']} ({t['negconv']}) | "
              f"{t['spur']} | "
              f"{t['wall']:.1f} |")


if __name__ == "__main__":
    main()
