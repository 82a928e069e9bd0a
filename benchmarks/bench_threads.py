"""Threads and size scaling of the engine, each measurement in a fresh process, interleaved.

``python benchmarks/bench_threads.py`` (the default, for a quiet moment: one command) prints the
1-against-2-thread table at N = 10^5 (2D φ = 0.9 and 3D φ = 0.72; euler elastic and pc2 elastic +
gas_film) and the paper preset φ = 0.90 on 1 and 2 threads, with the load average next to every
row: a speed-up means something only on idle cores (a load average above the core count makes
the threaded runs wait for each other's time slices). Options: ``--threads 1,2``,
``--rounds 2``, ``--sizes 100000``, ``--no-paper``.

``python benchmarks/bench_threads.py --scaling [--sizes 1000,...,1000000]``: one thread,
euler elastic, 2D and 3D, particle-steps per second (wall and process CPU) against N, and the
memory increment per bubble ``(RSS(N_max) - RSS(10^4)) / (N_max - 10^4)`` of peak RSS.
With ``--ab OLD_BACKEND`` (``--sizes``, ``--dims``, ``--rounds``, ``--steps``, ``--warm``):
another source tree against this one, interleaved, per-core rates side by side and whether the
two end on the same positions bit for bit; ``--concurrent`` runs the two trees' processes at
the same time in every round, one on each core, so that a host whose speed drifts between
runs slows both alike. The ratio of each round and the new tree's rate in each round are
printed with their medians. A tree from
before the threaded kernels runs on its one thread.

``python benchmarks/bench_threads.py --scaling --interleave [--sizes 10000,1000000]
[--dims 2,3] [--steps 100] [--warm 20] [--block 10] [--rounds 3]``: the per-bubble cost of the
largest N against the smallest, both foams stepped in one process, taking turns in blocks of
``--block`` steps (one thread, euler elastic, the same protocol at both sizes), so that a host
whose speed drifts from minute to minute slows both alike. Each round starts both foams
afresh (the same trajectories every round); the ratio of each round and their median are
printed. A turn leaves the caches to the other foam: the smaller one then reloads its few MB
(about 0.1 ms against a block of ~20 ms at N = 10^4), so the ratio is, if anything, a little
low.

Results are bit-identical for every thread count (tests/hard/test_threads.py): only the time
differs. Rates are the best of the rounds; ``spread`` is best / worst.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BACKEND = [os.path.join(ROOT, "backend")]  # --backend: another source tree's

STEP_CODE = """
import hashlib, json, resource, sys, time
sys.path.insert(0, {here!r})
import contextlib
import numba
try:
    from foamlab.engine.parallel import use_threads
except ImportError:  # a source tree from before the threaded kernels (--ab): one thread
    def use_threads(k):
        return contextlib.nullcontext()
from bench_engine import _sim
dim, n, steps, pc2, k, warm = {dim}, {n}, {steps}, {pc2}, {threads}, {warm}
integ = {{"method": "pc2", "tol": 1e-6}} if pc2 else None
eff = ("elastic", "gas_film") if pc2 else ("elastic",)
sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72, eff, integ)
with use_threads(k):
    for _ in range(warm):
        sim.integrator.step(dyn, sim.state)
    b0 = sim.pairs.n_builds
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        sim.integrator.step(dyn, sim.state)
    w, cp = time.perf_counter() - t, time.process_time() - c
print(json.dumps({{"wall_ps": n * steps / w, "cpu_ps": n * steps / cp, "wall_s": w,
                  "builds": sim.pairs.n_builds - b0, "pairs_per_bubble": sim.pairs.n_pairs / n,
                  "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "x_hash": hashlib.sha1(sim.state.x.tobytes()).hexdigest()[:12]}}))
"""

INTERLEAVE_CODE = """
import json, sys, time
sys.path.insert(0, {here!r})
from foamlab.engine.parallel import use_threads
from bench_engine import _sim
dim, sizes, steps, warm, block = {dim}, {sizes}, {steps}, {warm}, {block}
sims = [_sim(n, dim, 0.9 if dim == 2 else 0.72) for n in sizes]
cpu = [0.0 for _ in sizes]
with use_threads(1):
    for sim, dyn in sims:
        for _ in range(warm):
            sim.integrator.step(dyn, sim.state)
    b0 = [sim.pairs.n_builds for sim, _ in sims]
    done, turn = 0, 0
    while done < steps:
        k = min(block, steps - done)
        for a in ((0, 1) if turn % 2 == 0 else (1, 0)):  # each foam goes first in turn
            sim, dyn = sims[a]
            c = time.process_time()
            for _ in range(k):
                sim.integrator.step(dyn, sim.state)
            cpu[a] += time.process_time() - c
        done += k
        turn += 1
print(json.dumps({{"sizes": sizes, "cpu_s": cpu,
                  "builds": [sim.pairs.n_builds - b for (sim, _), b in zip(sims, b0)]}}))
"""

PAPER_CODE = """
import json, sys, time
import foamlab
from foamlab.scene import load_scene
sc = foamlab.presets.get_preset("paper-phi-0.90")
sc["resources"] = {{"threads": {threads}}}
sc = load_scene(sc)
t = time.perf_counter()
foamlab.run(sc)
print(json.dumps({{"wall_s": time.perf_counter() - t}}))
"""


def _start(code: str, threads: int, backend: str | None = None) -> subprocess.Popen:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(threads, 1)),
               OMP_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=backend or BACKEND[0])
    return subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=7200)
    if proc.returncode:
        raise SystemExit(err[-2000:])
    return json.loads(out.strip().splitlines()[-1])


def _run(code: str, threads: int, backend: str | None = None) -> dict:
    return _result(_start(code, threads, backend))


def _step_code(dim: int, n: int, threads: int, pc2: bool, steps: int | None = None,
               warm: int = 20) -> str:
    steps = steps or max(20, min(2000, 3_000_000 // n))
    return STEP_CODE.format(here=HERE, dim=dim, n=n, steps=steps, pc2=pc2, threads=threads,
                            warm=warm)


def step_rate(dim: int, n: int, threads: int, pc2: bool, steps: int | None = None,
              backend: str | None = None, warm: int = 20) -> dict:
    return _run(_step_code(dim, n, threads, pc2, steps, warm), threads, backend)


def load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "?"


def _g(v: float) -> str:
    return f"{v:.3g}"


def threads_table(sizes, threads, rounds, paper: bool) -> None:
    print(f"# cores {os.cpu_count()}, threads {threads}, rounds {rounds}", flush=True)
    print("| dim | method | N | " + " | ".join(f"{t} thread(s) [particle-steps/s, spread]"
                                             for t in threads) +
          " | speed-up | load average |")
    print("|---|---|---|" + "---|" * len(threads) + "---|---|")
    for dim in (2, 3):
        for pc2 in (False, True):
            for n in sizes:
                res: dict[int, list] = {t: [] for t in threads}
                before = load()
                for r in range(rounds):
                    for t in (threads if r % 2 == 0 else threads[::-1]):
                        res[t].append(step_rate(dim, n, t, pc2))
                best = {t: max(x["wall_ps"] for x in res[t]) for t in threads}
                cells = [f"{_g(best[t])}, {max(x['wall_ps'] for x in res[t]) / min(x['wall_ps'] for x in res[t]):.2f}"  # noqa: E501
                         for t in threads]
                print(f"| {dim}D | {'pc2 elastic+gas_film' if pc2 else 'euler elastic'} | {n} | "
                      + " | ".join(cells) + f" | {best[threads[-1]] / best[threads[0]]:.2f} | "
                      f"{before} → {load()} |", flush=True)
    if paper:
        res = {t: [] for t in threads}
        before = load()
        for r in range(rounds):
            for t in (threads if r % 2 == 0 else threads[::-1]):
                res[t].append(_run(PAPER_CODE.format(threads=t), t)["wall_s"])
        print("\n| paper preset φ = 0.90 | " + " | ".join(f"{t} thread(s)" for t in threads)
              + " | speed-up | load average |")
        print("|---|" + "---|" * len(threads) + "---|---|")
        print("| wall (best; all) | " + " | ".join(
            f"{min(res[t]):.1f} s; {', '.join(f'{w:.1f}' for w in res[t])}" for t in threads)
            + f" | {min(res[threads[0]]) / min(res[threads[-1]]):.2f} | {before} → {load()} |",
            flush=True)


def scaling(sizes, rounds, steps) -> None:
    # the same steps after the same 20 warm-up steps at every size: the random packing
    # relaxes fast at first, with many pair-list builds, so the phase must match
    print(f"# one thread, euler elastic; {steps} steps after 20 at every N; rounds {rounds}",
          flush=True)
    print("| dim | N | particle-steps/s (wall, best) | spread | per core (process CPU) | "
          "pairs per bubble | builds | peak RSS | load average |")
    print("|---|---|---|---|---|---|---|---|---|")
    for dim in (2, 3):
        rss = {}
        for n in sizes:
            before = load()
            rs = [step_rate(dim, n, 1, False, steps) for _ in range(rounds)]
            w = [x["wall_ps"] for x in rs]
            rss[n] = min(x["rss"] for x in rs)
            print(f"| {dim}D | {n} | {_g(max(w))} | {max(w) / min(w):.2f} | "
                  f"{_g(max(x['cpu_ps'] for x in rs))} | {rs[0]['pairs_per_bubble']:.2f} | "
                  f"{rs[0]['builds']} | {rss[n] / 2**20:.0f} MiB | {before} → {load()} |",
                  flush=True)
        hi = max(sizes)
        lo = 10_000 if 10_000 in sizes and hi > 10_000 else min(sizes)
        if hi > lo:
            print(f"# {dim}D memory increment (RSS({hi}) - RSS({lo})) / {hi - lo} = "
                  f"{(rss[hi] - rss[lo]) / (hi - lo):.0f} bytes per bubble", flush=True)


def scaling_ab(old: str, sizes, rounds, steps, dims=(2, 3), warm: int = 20,
               concurrent: bool = False) -> None:
    """One thread, euler elastic: ``old`` (another source tree's backend folder) against this
    tree, a fresh process each, taking turns in every round (old first in even rounds);
    per-core rates from process CPU time, best of the rounds, and whether both end on the
    same positions (bit for bit). ``concurrent``: in every round the two processes run at
    the same time, one on each core, so that both see the same minutes of a host whose speed
    drifts. The ratio of each round (the two processes of the round, one after the other or
    at the same time) and the new tree's rate in each round are printed with their medians."""
    print(f"# one thread, euler elastic; {steps} steps after {warm}; rounds {rounds}; "
          f"old = {old}{'; old and new at the same time' if concurrent else ''}",
          flush=True)
    print("| dim | N | old per core (CPU, best) | new per core | new/old | old wall | new wall | "
          "same bits | old peak RSS | new peak RSS | load average |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for dim in dims:
        for n in sizes:
            before = load()
            res = {"old": [], "new": []}
            for r in range(rounds):
                tags = ("old", "new") if r % 2 == 0 else ("new", "old")
                if concurrent:
                    code = _step_code(dim, n, 1, False, steps, warm)
                    procs = {tag: _start(code, 1, old if tag == "old" else BACKEND[0])
                             for tag in tags}
                    for tag in tags:
                        res[tag].append(_result(procs[tag]))
                    continue
                for tag in tags:
                    be = old if tag == "old" else BACKEND[0]
                    res[tag].append(step_rate(dim, n, 1, False, steps, backend=be, warm=warm))
            per = [b["cpu_ps"] / a["cpu_ps"] for a, b in zip(res["old"], res["new"],
                                                               strict=True)]
            print(f"# {dim}D N = {n}: new/old in each round "
                  f"{', '.join(f'{v:.2f}' for v in per)}; median "
                  f"{sorted(per)[len(per) // 2]:.2f}; new per core in each round "
                  f"{', '.join(_g(x['cpu_ps']) for x in res['new'])}; median "
                  f"{_g(sorted(x['cpu_ps'] for x in res['new'])[len(per) // 2])}", flush=True)
            cpu = {k: max(x["cpu_ps"] for x in v) for k, v in res.items()}
            wall = {k: max(x["wall_ps"] for x in v) for k, v in res.items()}
            rss = {k: min(x["rss"] for x in v) / 2**20 for k, v in res.items()}
            same = len({x["x_hash"] for v in res.values() for x in v}) == 1
            print(f"| {dim}D | {n} | {_g(cpu['old'])} | {_g(cpu['new'])} | "
                  f"{cpu['new'] / cpu['old']:.2f} | {_g(wall['old'])} | {_g(wall['new'])} | "
                  f"{'yes' if same else 'NO'} | {rss['old']:.0f} MiB | {rss['new']:.0f} MiB | "
                  f"{before} → {load()} |", flush=True)


def scaling_interleaved(sizes, rounds, steps, dims=(2, 3), warm: int = 20,
                        block: int = 10) -> None:
    """Per-bubble cost of max(sizes) against min(sizes), both foams in one process taking
    turns in blocks of ``block`` steps (module docstring)."""
    lo, hi = min(sizes), max(sizes)
    print(f"# one thread, euler elastic; {steps} steps after {warm}; N = {lo} and {hi} in one "
          f"process, taking turns every {block} steps; rounds {rounds}", flush=True)
    print(f"| dim | per-bubble cost, N = {hi} against {lo}, each round | median | builds "
          "(small, large) | CPU s (small, large), best round | load average |")
    print("|---|---|---|---|---|---|")
    for dim in dims:
        before = load()
        per, res = [], []
        for _ in range(rounds):
            code = INTERLEAVE_CODE.format(here=HERE, dim=dim, sizes=[lo, hi], steps=steps,
                                          warm=warm, block=block)
            r = _run(code, 1)
            res.append(r)
            per.append((r["cpu_s"][1] / hi) / (r["cpu_s"][0] / lo))
        best = min(res, key=lambda r: sum(r["cpu_s"]))
        print(f"| {dim}D | {', '.join(f'{v:.2f}' for v in per)} | "
              f"{sorted(per)[len(per) // 2]:.2f} | {best['builds'][0]}, {best['builds'][1]} | "
              f"{best['cpu_s'][0]:.3g}, {best['cpu_s'][1]:.3g} | {before} → {load()} |",
              flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scaling", action="store_true")
    ap.add_argument("--sizes", default=None)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--no-paper", action="store_true")
    ap.add_argument("--steps", type=int, default=100, help="--scaling: steps at every N")
    ap.add_argument("--backend", default=None, help="the foamlab package's parent folder "
                    "to measure (default: this tree's backend/)")
    ap.add_argument("--ab", default=None, metavar="OLD_BACKEND",
                    help="--scaling: also run this other source tree's backend folder, "
                    "interleaved, and compare (rates, bits, peak RSS)")
    ap.add_argument("--dims", default="2,3", help="--scaling --ab: the dimensions")
    ap.add_argument("--warm", type=int, default=20, help="--scaling --ab: steps before the "
                    "timed ones (the engine benchmark's protocol: --warm 100 --steps 500)")
    ap.add_argument("--concurrent", action="store_true", help="--scaling --ab: the old and "
                    "the new tree's processes at the same time in every round, one a core")
    ap.add_argument("--interleave", action="store_true", help="--scaling: the largest and "
                    "the smallest N in one process, taking turns in blocks of steps")
    ap.add_argument("--block", type=int, default=10, help="--scaling --interleave: steps a "
                    "turn")
    a = ap.parse_args(argv)
    if a.backend:
        BACKEND[0] = a.backend
    if a.scaling and a.ab:
        sizes = [int(s) for s in (a.sizes or "10000,100000").split(",")]
        scaling_ab(a.ab, sizes, a.rounds, a.steps, [int(d) for d in a.dims.split(",")],
                   a.warm, a.concurrent)
    elif a.scaling and a.interleave:
        sizes = [int(s) for s in (a.sizes or "10000,1000000").split(",")]
        scaling_interleaved(sizes, a.rounds, a.steps, [int(d) for d in a.dims.split(",")],
                            a.warm, a.block)
    elif a.scaling:
        sizes = [int(s) for s in (a.sizes or "1000,10000,100000,1000000").split(",")]
        scaling(sizes, a.rounds, a.steps)
    else:
        sizes = [int(s) for s in (a.sizes or "100000").split(",")]
        threads_table(sizes, [int(t) for t in a.threads.split(",")], a.rounds, not a.no_paper)


if __name__ == "__main__":
    main(sys.argv[1:])
