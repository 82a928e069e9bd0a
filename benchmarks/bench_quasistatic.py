"""Cost of coarsening per unit t*: explicit pc2 at several epsilon against the quasistatic
integrator, measured in one process, interleaved (docs/benchmarks.md "Quasistatic").

The paper's protocol (2D, phi 0.9, radii mean 0.006 cv 0.21) is prepared once (compress,
relax with pc2); every run starts from that state and coarsens over the same t* window. Each
round runs every method once, in turn; the figure is the median over rounds of wall time /
t* window (and the same for the process's CPU time, steadier on a shared machine). Also
printed: steps, rejected steps, and for the quasistatic run the equilibrations, Newton
iterations, gradient flows and their steps, factorisations, symbolic analyses, and the
Hessian's factorisation backend (``$FOAMLAB_QS_BACKEND``). Run:
``python benchmarks/bench_quasistatic.py [--n 300] [--window 0.1] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

EPSILONS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4)


def prepared(n: int, phi: float, seed: int):
    from foamlab.scene.presets import paper_scene
    from foamlab.studies.accuracy.study import prepare_study_scene

    sc = paper_scene(phi, n=n, seed=seed)
    sc["probes"] = {}
    sc["output"] = {"series_dt_star": 0.1, "snapshots": 0}
    base, _ = prepare_study_scene(sc)
    return base


def variant(base, method: str, epsilon: float, window: float, qs: dict, flow=None):
    from foamlab.scene import load_scene

    d = base.model_dump()
    d["stages"][0]["until"] = {"t_star": window}
    if method == "quasistatic":
        d["stages"][0]["integrator"] = {"method": "quasistatic"}
        d["integrator"]["quasistatic"].update(qs)
        if flow:
            d["integrator"]["quasistatic"]["flow"] = flow
    else:
        d["physics"]["epsilon"] = epsilon
    return load_scene(d)


def run(scene) -> dict:
    from foamlab.engine.simulation import Simulation

    sim = Simulation(scene)
    t0, c0 = time.perf_counter(), time.process_time()
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    done["bench_wall"] = time.perf_counter() - t0
    done["bench_cpu"] = time.process_time() - c0
    return done


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--window", type=float, default=0.1, help="t* coarsened per run")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--epsilons", default=",".join(f"{e:g}" for e in EPSILONS))
    ap.add_argument("--qs-tol", type=float, default=1e-6)
    ap.add_argument("--qs-ftol", type=float, default=1e-8)
    ap.add_argument("--qs-backends", default="",
                    help="comma-separated Hessian backends (pardiso, native, scipy), each a "
                         "quasistatic row; default: $FOAMLAB_QS_BACKEND or auto")
    ap.add_argument("--qs-flows", default="",
                    help="comma-separated integrator.quasistatic.flow values (implicit, "
                         "explicit), each a quasistatic row; default: the scene default")
    args = ap.parse_args(argv)
    eps = [float(e) for e in args.epsilons.split(",") if e]
    base = prepared(args.n, args.phi, 1)
    qs = {"tol": args.qs_tol, "ftol": args.qs_ftol}
    backends = [b for b in args.qs_backends.split(",") if b] or [None]
    flows = [f for f in args.qs_flows.split(",") if f] or [None]
    methods = [("pc2", e) for e in eps] + [("quasistatic", None, b, fl) for b in backends
                                           for fl in flows]
    env0 = os.environ.get("FOAMLAB_QS_BACKEND")

    def use_backend(m):
        b = m[2] if len(m) > 2 and m[2] else env0
        if b:
            os.environ["FOAMLAB_QS_BACKEND"] = b
        else:
            os.environ.pop("FOAMLAB_QS_BACKEND", None)

    for m in methods[len(eps):]:
        use_backend(m)
        run(variant(base, "quasistatic", 1e-3, 0.01, qs, m[3]))  # compile the kernels
    walls: dict = {m: [] for m in methods}
    cpus: dict = {m: [] for m in methods}
    last: dict = {}
    for _ in range(args.rounds):
        for m in methods:
            use_backend(m)
            d = run(variant(base, m[0], m[1] or 1e-3, args.window, qs,
                            m[3] if len(m) > 3 else None))
            walls[m].append(d["bench_wall"] / args.window)
            cpus[m].append(d["bench_cpu"] / args.window)
            last[m] = d
    from foamlab.engine.quasistatic import factor_backend

    use_backend(("", None, None))
    print(f"N = {base.n}, phi = {args.phi}, t* window {args.window}, {args.rounds} rounds, "
          f"default quasistatic Hessian backend {factor_backend()}")
    print(f"{'method':<12}{'epsilon':>9}{'s per t*':>11}{'cpu s/t*':>10}{'steps':>8}"
          f"{'rejected':>9}  notes")
    for m in methods:
        d = last[m]
        note = ""
        if m[0] == "quasistatic":
            q = d["integrator"].get("quasistatic", {})
            note = (f"backend {m[2] or 'default'}, flow {m[3] or 'default'}, "
                    f"equilibrations {q.get('relaxations')}, "
                    f"Newton {q.get('newton_steps')}, "
                    f"flows {q.get('flows')}, flow steps {q.get('flow_steps')}, "
                    f"factorisations {q.get('factorizations')}, analyses {q.get('analyses')}, "
                    f"events {q.get('events')}, explicit steps {q.get('explicit_steps')}")
        st = d["stages"][-1]
        print(f"{m[0]:<12}{(m[1] if m[1] else float('nan')):>9.0e}"
              f"{statistics.median(walls[m]):>11.2f}{statistics.median(cpus[m]):>10.2f}"
              f"{st['steps_accepted']:>8}"
              f"{st['steps_rejected']:>9}  {d['stop_reason']} {note}")


if __name__ == "__main__":
    main()
