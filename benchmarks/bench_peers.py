"""foamlab's engine next to JAX-MD and LAMMPS on the same workload, interleaved, in one run.

The workload is the engine's euler elastic 2D benchmark (``benchmarks/bench_engine.py``):
phi = 0.90, Gaussian radii mean 0.006 cv 0.21, harmonic overlap force, overdamped, explicit
Euler dt = 0.1; the peers' scripts are ``benchmarks/peers/`` (``common.py`` states it). Each
code runs in its own process, one thread each (``OMP_NUM_THREADS=1``, XLA single-threaded,
numba on one thread), and the codes take turns within every round (the order rotates), so a
load change on a shared machine falls on all of them alike; the best round is reported.

The peers need their own environment, ignored by git:
``python3 -m venv .peers && .peers/bin/pip install jax jax-md lammps scipy``; LAMMPS's wheel
also needs MPICH's library under the name ``libmpi.so.12``: ``apt-get install -y libmpich12 &&
mkdir -p mpilib && ln -sf /usr/lib/x86_64-linux-gnu/libmpich.so.12 mpilib/libmpi.so.12``.
A code whose environment is missing is reported as None. Not part of CI. Run:
``python benchmarks/bench_peers.py [--sizes 3000,30000] [--rounds 3] [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEERS = os.path.join(HERE, "peers")

OURS = r"""
import sys
sys.path.insert(0, sys.argv[3])
import numba
numba.set_num_threads(1)
from bench_engine import throughput
r = throughput(int(sys.argv[1]), int(sys.argv[2]), warm=100)
print(f"foamlab particle-steps/s={r['particle_steps_per_s']:.4e}")
"""


def _env():
    return dict(os.environ, LD_LIBRARY_PATH=os.path.join(ROOT, "mpilib"), OMP_NUM_THREADS="1",
                NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
                XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
                PYTHONPATH=os.path.join(ROOT, "backend"))


def _rate(cmd) -> float | None:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=1800)
    except subprocess.TimeoutExpired:
        return None
    vals = re.findall(r"particle-steps/s=([0-9.eE+-]+)", out.stdout)
    if not vals:
        sys.stderr.write(f"{cmd[1]}: no result ({out.stderr.strip()[-300:]})\n")
    return float(vals[-1]) if vals else None


def codes(n: int, steps: int, quick: bool) -> dict:
    """name -> command line, for the codes that can run here."""
    out = {"foamlab": [sys.executable, "-c", OURS, str(n), str(steps), HERE]}
    py = os.path.join(ROOT, ".peers", "bin", "python")
    if quick or not os.path.exists(py):
        return out
    out["jax_md"] = [py, os.path.join(PEERS, "jaxmd_peer.py"), str(n), str(steps)]
    out["lammps_hooke"] = [py, os.path.join(PEERS, "lammps_peer.py"), str(n), str(steps),
                           "hooke"]
    out["lammps_exact"] = [py, os.path.join(PEERS, "lammps_peer.py"), str(n),
                           str(max(100, steps // 4)), "exact"]
    return out


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="3000,30000")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="foamlab only")
    args = ap.parse_args(argv)
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        steps = max(200, 6_000_000 // n)
        cmds = codes(n, steps, args.quick)
        names = list(cmds)
        seen: dict[str, list] = {k: [] for k in names}
        for r in range(args.rounds):
            k = r % len(names)
            for name in names[k:] + names[:k]:  # rotate the order each round
                v = _rate(cmds[name])
                seen[name].append(v)
                print(f"N={n} round {r + 1} {name}: {v}", flush=True)
        best = {k: max((v for v in vs if v), default=None) for k, vs in seen.items()}
        ours = best["foamlab"]
        row = {"bench": "peers euler elastic 2D", "n": n, "steps": steps, **best,
               "rounds": {k: vs for k, vs in seen.items()}}
        for k in names[1:]:
            row[f"foamlab_over_{k}"] = ours / best[k] if ours and best[k] else None
        try:
            row["loadavg"] = os.getloadavg()
        except OSError:
            pass
        print(row, flush=True)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
