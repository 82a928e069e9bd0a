"""foamlab's engine next to JAX-MD and LAMMPS on the same workload, in one run.

The peers' scripts live in the project's shared folder (``shared/bench``); they need a
separate environment (``python3 -m venv .peers && .peers/bin/pip install jax jax-md lammps
scipy``; LAMMPS also needs ``libmpich12`` and ``mpilib/libmpi.so.12``, see that folder's
README). Not part of CI. Run: ``python benchmarks/bench_peers.py [--sizes 3000,30000]``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def peer(script: str, n: int, steps: int, extra=()) -> float | None:
    py = os.path.join(ROOT, ".peers", "bin", "python")
    path = os.path.join(ROOT, "..", "shared", "bench", script)
    if not (os.path.exists(py) and os.path.exists(path)):
        return None
    env = dict(os.environ, LD_LIBRARY_PATH=os.path.join(ROOT, "mpilib"),
               OMP_NUM_THREADS="1", XLA_FLAGS="--xla_cpu_multi_thread_eigen=false "
               "intra_op_parallelism_threads=1")
    out = subprocess.run([py, path, str(n), str(steps), *extra], capture_output=True,
                         text=True, env=env, timeout=1800)
    vals = re.findall(r"particle-steps/s[=:\s]+([0-9.eE+-]+)", out.stdout)
    return max(float(v) for v in vals) if vals else None


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="3000,30000")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    from bench_engine import throughput

    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        steps = max(200, 6_000_000 // n)
        ours = throughput(n, steps, warm=100)["particle_steps_per_s"]
        jax = None if args.quick else peer("jaxmd_bench.py", n, steps)
        lmp = None if args.quick else peer("lammps_bench.py", n, steps, ["hooke"])
        row = {"bench": "peers euler elastic 2D", "n": n, "foamlab": ours, "jax_md": jax,
               "lammps_hooke": lmp,
               "foamlab_over_lammps": ours / lmp if lmp else None,
               "foamlab_over_jax_md": ours / jax if jax else None}
        print(row, flush=True)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
