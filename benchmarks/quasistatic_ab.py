"""Before/after cost of the quasistatic integrator, interleaved, beside explicit pc2
(docs/benchmarks.md "Quasistatic, fourth round").

Each run is its own process (``quasistatic_profile.py --no-timers`` for the quasistatic
rows, ``--pc2 EPS`` for the explicit ones), all from one prepared state (``--state``), in
turn, ``--rounds`` times; ``--before DIR`` is a ``backend`` folder holding the code to
compare against (e.g. a checkout of an earlier commit), run the same way. Prints CPU and
wall seconds per t* (the smallest over rounds; the machine is shared) and the counts.
Run: ``python benchmarks/quasistatic_ab.py --n 300 --window 1.0 --before /path/backend``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def one(backend: str, args, extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([backend, HERE] + [p for p in
                                         env.get("PYTHONPATH", "").split(os.pathsep)
                                         if p and not p.rstrip("/").endswith("backend")])
    cmd = [sys.executable, os.path.join(HERE, "quasistatic_profile.py"), "--n", str(args.n),
           "--window", str(args.window), "--state", args.state, "--no-timers", *extra]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--window", type=float, default=0.3)
    ap.add_argument("--state", required=True, help="prepared scene (JSON; made if absent)")
    ap.add_argument("--before", default="", help="backend folder of the code before")
    ap.add_argument("--epsilons", default="1e-3,1e-4")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    after = os.path.join(os.path.dirname(HERE), "backend")
    rows = [(f"pc2 {e}", after, ["--pc2", e]) for e in args.epsilons.split(",") if e]
    if args.before:
        rows.append(("quasistatic before", args.before, []))
    rows.append(("quasistatic after", after, []))
    one(after, args, ["--window", "0.002"])  # prepare the state, compile
    if args.before:
        one(args.before, args, ["--window", "0.002"])
    res: dict = {r[0]: [] for r in rows}
    for _ in range(args.rounds):
        for name, backend, extra in rows:
            res[name].append(one(backend, args, extra))
    print(f"N = {args.n}, t* window {args.window}, {args.rounds} rounds (smallest CPU)")
    print(f"{'run':<20}{'cpu s/t*':>10}{'wall s/t*':>11}  counts")
    for name, *_ in rows:
        best = min(res[name], key=lambda d: d["cpu"])
        keys = ("acc", "rej", "factorizations", "flows", "flow_steps", "n")
        counts = ", ".join(f"{k} {best[k]}" for k in keys if k in best)
        print(f"{name:<20}{best['cpu'] / args.window:>10.2f}{best['wall'] / args.window:>11.2f}"
              f"  {counts}")


if __name__ == "__main__":
    main()
