"""Engine throughput, per-effect cost, memory, JIT start and the paper preset's wall time.

Workload as in the peers' scripts (2D periodic, phi = 0.9, Gaussian radii mean 0.006 cv 0.21,
random placement, F0 = <R>, mu0 = 1, explicit Euler dt = 0.1): particle-steps per second on
one core, float64. Run: ``python benchmarks/bench_engine.py [--quick] [--only NAME]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np


def _sim(n, dim=2, phi=0.9, effects=("elastic",), integrator=None, seed=1, epsilon=1e-3):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    integ = integrator or {"method": "euler", "dt": 0.1}
    sc = load_scene({"n": n, "dim": dim, "phi": phi, "seed": seed, "integrator": integ,
                     "physics": {"epsilon": epsilon},
                     "stages": [{"effects": list(effects), "until": {"steps": 10**9}}],
                     "output": {"snapshots": 0}}, max_n=10**7)
    sim = Simulation(sc)
    dyn = sim._make_dynamics(0)
    dyn.start(0.0, sim.state)
    return sim, dyn


def throughput(n, steps, dim=2, effects=("elastic",), integrator=None, warm=20, phi=0.9,
               epsilon=1e-3):
    """Particle-steps/s of the step loop (after ``warm`` steps)."""
    sim, dyn = _sim(n, dim, phi, effects, integrator, epsilon=epsilon)
    for _ in range(warm):
        sim.integrator.step(dyn, sim.state)
    b0 = sim.pairs.n_builds
    t = time.perf_counter()
    for _ in range(steps):
        sim.integrator.step(dyn, sim.state)
    wall = time.perf_counter() - t
    return {"n": n, "dim": dim, "effects": "+".join(effects),
            "method": (integrator or {"method": "euler"})["method"], "steps": steps,
            "wall_s": round(wall, 3), "particle_steps_per_s": n * steps / wall,
            "us_per_step": 1e6 * wall / steps, "pair_builds": sim.pairs.n_builds - b0,
            "pairs_per_bubble": sim.pairs.n_pairs / n}


def bare_elastic_loop(n, steps, warm=100, dt=0.1):
    """Euler with the elastic kernel called directly: no stage, no effect registry, no gas
    code anywhere. The reference that an elastic-only stage must match."""
    from foamlab.engine.effects.elastic import scaled_elastic_forces
    from foamlab.engine.integrators import axpy

    sim, _ = _sim(n)
    st, pl = sim.state, sim.pairs
    f0, mu0 = sim.consts.f0, sim.consts.mu0
    v = np.zeros_like(st.x)
    pl.build(st.x, st.rad, st.box, 0.0, wrap=True)
    order = pl.cell_order  # the same memory order the engine uses
    st.x, st.rad = np.ascontiguousarray(st.x[order]), st.rad[order]

    def step():
        pl.ensure(st.x, st.rad, st.box, 0.0, wrap=True)
        r, d, s = pl.geometry(st.x, st.rad, st.box, 0.0)
        v[:] = 0.0
        scaled_elastic_forces(r, d, s, pl.pi, pl.pj, f0, mu0, v)
        axpy(dt, v, st.x)

    for _ in range(warm):
        step()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    wall = time.perf_counter() - t
    return {"n": n, "effects": "bare elastic kernel loop", "steps": steps,
            "particle_steps_per_s": n * steps / wall, "us_per_step": 1e6 * wall / steps}


def memory_1e6() -> dict:
    """Peak RSS of a subprocess that builds and steps a 10^6-bubble 2D foam."""
    code = ("import resource,sys; sys.path.insert(0,'benchmarks');"
            "from bench_engine import throughput;"
            "r=throughput(1_000_000, 100, warm=100);"
            "print(r['particle_steps_per_s']);"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=os.path.dirname(os.path.dirname(__file__)) or ".")
    lines = out.stdout.strip().splitlines()
    kb = int(lines[-1])
    return {"n": 1_000_000, "peak_rss_MB": kb / 1024, "bytes_per_bubble": kb * 1024 / 1e6,
            "particle_steps_per_s": float(lines[-2])}


def jit_start() -> dict:
    """Cold compile (empty numba cache dir) versus warm start (cached), in subprocesses."""
    import tempfile

    code = ("import time; t=time.perf_counter(); import foamlab;"
            "foamlab.run({'n': 50, 'phi': 0.9, 'stages': [{'effects': ['elastic','gas_film'],"
            "'until': {'steps': 5}}], 'output': {'snapshots': 0}});"
            "print(time.perf_counter()-t)")
    res = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_s", "warm_s"):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], env=env, check=True,
                           capture_output=True)
            res[label] = time.perf_counter() - t
    return res


def paper_preset(phi=0.90) -> dict:
    """Wall time of the paper preset (N = 3000, eps = 1e-3, tol 1e-6) to N < 300, no probes."""
    import foamlab
    from foamlab.scene.presets import get_preset

    sc = get_preset(f"paper-phi-{phi:.2f}")
    sc["probes"] = {}
    sc["output"] = {"series_dt_star": 1.0, "snapshots": 0}
    t = time.perf_counter()
    res = foamlab.run(sc)
    wall = time.perf_counter() - t
    s = res.summary
    return {"phi": phi, "wall_s": wall, "t_star_end": s["t_star_end"], "n_final": s["n_final"],
            "steps": s["integrator"]["accepted"], "rejected": s["integrator"]["rejected"],
            "stages": [(st["stop"], round(st["t_end"] - st["t_start"], 1),
                        st["steps_accepted"]) for st in s["stages"]]}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--only", default=None, help="throughput|effects|memory|jit|paper")
    args = ap.parse_args(argv)
    rows: list[dict] = []

    def want(name):
        return args.only in (None, name)

    if want("throughput"):
        # the same steps at every size (after the same warm-up): the random initial packing
        # relaxes fast at first (many pair-list builds), so the phase must match
        sizes = [1000, 10000] if args.quick else [1000, 10000, 100000]
        for n in sizes:
            rows.append({"bench": "euler elastic 2D", **throughput(n, 500, warm=100)})
        for n, steps in ([(1000, 500)] if args.quick else [(1000, 2000), (10000, 500)]):
            rows.append({"bench": "pc2 elastic+gas_film 2D",
                         **throughput(n, steps, effects=("elastic", "gas_film"),
                                      integrator={"method": "pc2", "tol": 1e-6})})
        for n, steps in ([(1000, 500)] if args.quick else [(1000, 1000), (10000, 300)]):
            rows.append({"bench": "euler elastic 3D",
                         **throughput(n, steps, dim=3, phi=0.7)})
    if want("effects"):
        n, steps = (3000, 300) if args.quick else (10000, 1000)
        # interleaved, best of three each: the machine is shared
        bares, stages = [], []
        for _ in range(3):
            bares.append(bare_elastic_loop(n, steps))
            stages.append(throughput(n, steps, warm=100, epsilon=1e-9))
        bare = max(bares, key=lambda r: r["particle_steps_per_s"])
        stage = max(stages, key=lambda r: r["particle_steps_per_s"])
        rows.append({"bench": "elastic-only stage vs bare kernel loop", **bare,
                     "stage_particle_steps_per_s": stage["particle_steps_per_s"],
                     "stage_over_bare": stage["particle_steps_per_s"]
                     / bare["particle_steps_per_s"]})
        for eff in (("elastic",), ("gas_film",), ("elastic", "gas_film"),
                    ("elastic", "gas_film", "gas_bulk")):
            # epsilon tiny: the same work per step, and no bubble vanishes under fixed-step euler
            rows.append({"bench": "per-effect cost",
                         **throughput(n, steps, effects=eff, warm=100, epsilon=1e-9)})
    if want("memory") and not args.quick:
        rows.append({"bench": "memory 2D", **memory_1e6()})
    if want("jit"):
        rows.append({"bench": "jit start", **jit_start()})
    if want("paper") and not args.quick:
        rows.append({"bench": "paper preset phi=0.90", **paper_preset(0.90)})
    for r in rows:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                          for k, v in r.items()}))
    return rows


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(__file__))
    main()
    _ = np, resource
