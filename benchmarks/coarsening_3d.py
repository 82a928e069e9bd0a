"""3D coarsening under the paper's protocol: how far a run gets before the box limit, and
whether it reaches a scaling state (docs/benchmarks.md "3D coarsening, measured";
docs/reproduction.md "3D coarsening").

``python benchmarks/coarsening_3d.py run --n 10000 --epsilon 1e-2 --out DIR`` writes the scene
(3D, φ = 0.80 unless ``--phi``, radii mean 0.006 cv 0.21, compress at rate 0.01 from φ = 0.45,
relax, then elastic + gas_film with pc2 at tol 1e-6 until N < 300 or t* = ``--t-star``) and runs
it with ``foamlab run`` into DIR/run (one thread unless ``--threads``), timing it.

``python benchmarks/coarsening_3d.py analyse DIR [DIR ...]`` prints, per run: the stop reason,
t* and N at the stop, the local exponents of ⟨R⟩ and of N in windows of t* (α from ⟨R⟩ and
α from N = −d ln N / (3 d ln t*): equal in a scaling state), the largest bubble against the
box from the snapshots, the removed fraction at fixed ages (to compare ε), and
``foamlab.analysis``'s α with its fit window.

``python benchmarks/coarsening_3d.py export DIR DEST [--every 0.5]`` copies a run's scene and
summary and its series thinned to a row per 0.5 t* (docs/data/coarsening-3d/).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

WINDOWS = [(5, 10), (10, 20), (20, 40), (40, 60), (60, 90), (90, 130), (130, 180), (180, 250),
           (250, 350), (350, 500), (500, 700), (700, 1000), (1000, 1400), (1400, 2000)]
AGES = (10, 25, 50, 100, 200, 400, 800)


def scene(n: int, phi: float, epsilon: float, t_star: float, seed: int) -> dict:
    return {
        "name": f"3D paper protocol N={n} phi={phi} epsilon={epsilon:g}",
        "seed": seed, "dim": 3, "n": n, "phi": phi,
        "radius": {"mean": 0.006, "cv": 0.21},
        "physics": {"epsilon": epsilon, "r_min": 0.1},
        "integrator": {"method": "pc2", "tol": 1e-6},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 0.01}},
            {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 1000}}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": 300, "t_star": t_star}},
        ],
        "output": {"series_dt_star": 0.1, "snapshots": 20, "radius_pdf": {"bins": 40}},
    }


def cmd_run(a) -> None:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene(a.n, a.phi, a.epsilon, a.t_star, a.seed)
    (out / "scene.json").write_text(json.dumps(sc, indent=1))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "foamlab.cli", "run", str(out / "scene.json"),
                    "--out", str(out / "run"), "--threads", str(a.threads), "--quiet"],
                   check=True)
    wall = time.perf_counter() - t0
    (out / "wall.json").write_text(json.dumps({"wall_s": wall, "threads": a.threads,
                                               "cpu": os.cpu_count()}))
    print(f"{sc['name']}: {wall:.0f} s")


def _slope(t, y, lo, hi):
    s = (t >= lo) & (t <= hi) & (y > 0)
    if s.sum() < 5 or t[s][-1] < 0.9 * hi:
        return None
    return float(np.polyfit(np.log(t[s]), np.log(y[s]), 1)[0])


def cmd_analyse(a) -> None:
    from foamlab.analysis.run import analyse_run

    for d in a.dirs:
        run = Path(d) / "run" if (Path(d) / "run").is_dir() else Path(d)
        summ = json.loads((run / "summary.json").read_text())
        ser = np.genfromtxt(run / "series.csv", delimiter=",", names=True)
        t, n, r = ser["t_star"], ser["N"], ser["mean_R_over_R_in"]
        n0 = summ["n_initial"]
        wall = Path(d) / "wall.json"
        print(f"\n## {summ.get('scene_name')}: stop {summ['stop_reason']} at t* = "
              f"{summ['t_star_end']:.1f}, N {n0} -> {summ['n_final']}"
              + (f", wall {json.loads(wall.read_text())['wall_s']:.0f} s" if wall.exists()
                 else f", wall {summ['wall_s']:.0f} s"))
        print("| t* window | d ln<R>/d ln t* | alpha from N | N at the window's ends |")
        print("|---|---|---|---|")
        for lo, hi in WINDOWS:
            sr, sn = _slope(t, r, lo, hi), _slope(t, n, lo, hi)
            if sr is None:
                continue
            s = (t >= lo) & (t <= hi)
            print(f"| {lo}-{hi} | {sr:+.3f} | {-sn / 3:.3f} | {n[s][0]:.0f} -> {n[s][-1]:.0f} |")
        print("removed fraction at t*: " + ", ".join(
            f"{age}: {1 - n[np.argmin(abs(t - age))] / n0:.3f}" for age in AGES
            if t[-1] >= age))
        snaps = sorted((run / "snapshots").glob("*.npz"))
        rows = []
        for f in snaps[::max(1, len(snaps) // 8)]:
            z = np.load(f)
            rad, box = z["radii"], z["box"]
            rows.append(f"t* {float(z['t_star']):.0f}: R_max/<R> {rad.max() / rad.mean():.1f}, "
                        f"2 R_max / L {2 * rad.max() / box.min():.3f}")
        print("largest bubble: " + "; ".join(rows))
        if len(snaps) >= 3:
            zs = [np.load(f) for f in snaps[1:]]
            ts = np.array([float(z["t_star"]) for z in zs])
            rm = np.array([2 * z["radii"].max() / z["box"].min() for z in zs])
            g = np.polyfit(np.log(ts), np.log(rm), 1)[0]
            print(f"2 R_max / L grows as t*^{g:.2f} (snapshots after the first); at this rate "
                  f"the box limit (0.5) scales as N0^{1 / (3 * g):.2f}")
        res = analyse_run(run)
        al = res.get("alpha", {})
        w = al.get("window") or [math.nan, math.nan]
        cons = res.get("consistency", {})
        an = cons.get("alpha_N") or {}
        rn = cons.get("ratio_N") or {}
        print(f"foamlab.analysis: alpha {_fmt(al.get('value'))} ± {_fmt(al.get('stderr'))} "
              f"over t* [{_fmt(w[0])}, {_fmt(w[1])}]; alpha from N there "
              f"{_fmt(an.get('value'))} ± {_fmt(an.get('stderr'))} (ratio "
              f"{_fmt(rn.get('value'))}, {_fmt(rn.get('deviation_sigma'))} sigma from 1)")


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def cmd_export(a) -> None:
    """The run's scene, summary and series thinned to one row per ``--every`` of t* (the
    first and last rows kept) into DEST (docs/data/coarsening-3d/<name>)."""
    import shutil

    src = Path(a.dir)
    run = src / "run" if (src / "run").is_dir() else src
    dest = Path(a.dest)
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(run / "scene.json", dest / "scene.json")
    summ = json.loads((run / "summary.json").read_text())
    if (src / "wall.json").exists():
        summ["study_wall"] = json.loads((src / "wall.json").read_text())
    (dest / "summary.json").write_text(json.dumps(summ, indent=1))
    lines = (run / "series.csv").read_text().splitlines()
    col = lines[0].split(",").index("t_star")
    keep, last = [lines[0]], -math.inf
    for i, line in enumerate(lines[1:]):
        t = float(line.split(",")[col])
        if t >= last + a.every or i == len(lines) - 2:
            keep.append(line)
            last = t
    (dest / "series.csv").write_text("\n".join(keep) + "\n")
    print(f"{dest}: {len(keep) - 1} of {len(lines) - 1} rows")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--n", type=int, default=10000)
    r.add_argument("--phi", type=float, default=0.80)
    r.add_argument("--epsilon", type=float, default=1e-2)
    r.add_argument("--t-star", type=float, default=2000.0)
    r.add_argument("--seed", type=int, default=1)
    r.add_argument("--threads", type=int, default=1)
    r.add_argument("--out", required=True)
    an = sub.add_parser("analyse")
    an.add_argument("dirs", nargs="+")
    ex = sub.add_parser("export")
    ex.add_argument("dir")
    ex.add_argument("dest")
    ex.add_argument("--every", type=float, default=0.5, help="t* between kept rows")
    a = ap.parse_args(argv)
    {"run": cmd_run, "analyse": cmd_analyse, "export": cmd_export}[a.cmd](a)


if __name__ == "__main__":
    main()
