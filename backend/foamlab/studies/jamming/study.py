"""The jamming study (docs/jamming.md): for each dimension, two sweeps run by ``foamlab sweep``
(local processes or a Dask scheduler), then the relaxed measures of every point
(:mod:`.measure`) and the fits (:mod:`foamlab.analysis.jamming`).

Protocol of a point (:func:`point_scene`): the model's radius distribution (Gaussian, mean
0.006, cv 0.21), positions uniformly at random directly at φ (an infinitely fast quench, as
O'Hern et al. 2003), no stage (elastic only, nothing integrated); the placement is then
relaxed at frozen radii to a stable minimum (largest force < 1e-10 F0, saddles pushed off)
and measured there: z, p and the G* record with G0 and its trust fields (:mod:`.measure`,
the G* probe's own functions). The same seed draws the same radii and the same fractional
positions at every φ, so one seed is one initial configuration quenched at a series of
densities, with its own φ_J.

1. **coarse** sweep: seeds × a fixed φ list across jamming;
2. per seed, φ_J from p(φ) of the coarse points (the analysis rule);
3. **fine** sweep: per seed, φ = φ_J(seed) + Δφ with Δφ log-spaced from 1e-3 to 1e-1, and two
   points just below φ_J(seed) (p ≈ 0 there);
4. every point is relaxed again and measured (``jamming.json``), and the analysis runs on all
   points of both sweeps.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ...analysis import jamming as ja
from .measure import MAX_STEPS, MEASURE_JSON, OMEGA, check_max_steps, measure_arrays, point_input

CONFIGS = {
    "quick": {
        "n": {2: 200, 3: 200}, "seeds": [1, 2, 3],
        "coarse": {2: [0.80, 0.83, 0.85, 0.87, 0.90], 3: [0.60, 0.63, 0.66, 0.69, 0.72]},
        "dphi": [2e-3, 6e-3, 2e-2, 6e-2], "below": [-3e-3],
    },
    "full": {
        "n": {2: 1000, 3: 500}, "seeds": [1, 2, 3],
        "coarse": {2: [0.82, 0.835, 0.845, 0.855, 0.87, 0.90, 0.95],
                   3: [0.62, 0.635, 0.645, 0.655, 0.67, 0.70, 0.75]},
        "dphi": [1e-3, 2.2e-3, 4.6e-3, 1e-2, 2.2e-2, 4.6e-2, 1e-1],
        "below": [-3e-3, -1e-3],
    },
}
RADIUS = {"mean": 0.006, "cv": 0.21}


def point_scene(dim: int, n: int, phi: float = 0.85, seed: int = 1) -> dict:
    """The scene of one jamming point (module doc): the bubbles placed at ``phi``, no stage
    (nothing is integrated), one snapshot (the placement, which :mod:`.measure` relaxes)."""
    return {"name": f"jamming {dim}D", "seed": int(seed), "dim": int(dim), "n": int(n),
            "phi": float(phi), "radius": dict(RADIUS), "physics": {"epsilon": 0.0},
            "stages": [], "output": {"snapshots": 1, "series_dt": None}}


def _sweep(folder: Path, base: dict, grid: dict, *, workers, scheduler) -> list[str]:
    """``foamlab sweep`` on ``base`` × ``grid`` into ``folder`` (a child process: the same
    command a user runs); returns the command line."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.json").write_text(json.dumps(base, indent=1))
    (folder / "grid.json").write_text(json.dumps(grid, indent=1))
    cmd = [sys.executable, "-m", "foamlab.cli", "sweep", str(folder / "base.json"),
           "--grid", str(folder / "grid.json"), "--out", str(folder / "sweep"), "--force",
           "--quiet"]
    if scheduler:
        cmd += ["--scheduler", str(scheduler)]
    elif workers:
        cmd += ["--workers", str(int(workers))]
    env = dict(os.environ)
    here = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode not in (0, 1) or not (folder / "sweep" / "sweep.json").is_file():
        raise RuntimeError(f"foamlab sweep failed (exit {res.returncode}): "
                           f"{res.stderr.strip()[-2000:]}")
    return cmd


def _measure_all(sweep_dir: Path, workers: int, scheduler=None, ftol: float = 1e-10,
                 max_steps: int = MAX_STEPS) -> None:
    """Measure every completed point of a sweep not measured yet (``jamming.json``): in
    ``workers`` local processes, or on the Dask cluster at ``scheduler`` (the arrays travel,
    no shared filesystem needed)."""
    doc = json.loads((sweep_dir / "sweep.json").read_text())
    folders = [sweep_dir / r["run"] for r in doc["points"] if r.get("status") == "completed"
               and not (sweep_dir / r["run"] / MEASURE_JSON).is_file()]
    if not folders:
        return
    inputs = [point_input(f) for f in folders]
    args = [(a, {**o, "ftol": ftol, "max_steps": max_steps}) for a, o in inputs]
    if scheduler:
        from distributed import Client

        with Client(scheduler, timeout="5s") as client:
            futs = client.map(measure_arrays, [a for a, _ in args], [o for _, o in args],
                              pure=False)
            results = client.gather(futs)
    elif workers <= 1 or len(args) == 1:
        results = [measure_arrays(a, o) for a, o in args]
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(args)),
                                 mp_context=get_context("spawn")) as pool:
            results = list(pool.map(measure_arrays, [a for a, _ in args],
                                    [o for _, o in args]))
    for f, res in zip(folders, results, strict=True):
        (f / MEASURE_JSON).write_text(json.dumps(res, indent=1))


def _fine_grid(cfg, seeds, phij: dict) -> dict:
    ss, ph = [], []
    for s in seeds:
        pj = phij.get(s)
        if pj is None:
            continue
        for d in list(cfg["below"]) + list(cfg["dphi"]):
            ss.append(int(s))
            ph.append(round(float(pj + d), 6))
    return {"zip": {"seed": ss, "phi": ph}}


def jamming_study(out_dir, *, quick: bool = False, dims=(2, 3), seeds=None, workers=None,
                  scheduler=None, n=None, ftol: float = 1e-10,
                  max_steps: int = MAX_STEPS) -> dict:
    """Run the study into ``out_dir`` (module doc) and return its JSON-able summary (also
    written to ``out_dir/summary.json``, the points to ``out_dir/points_<D>d.csv``):
    per dimension φ_J by each criterion ± error, the exponents ± errors, N, seeds, the points.
    ``quick``: N = 200, 3 seeds, fewer φ (a few minutes on 2 cores); full (default): N = 1000
    in 2D and 500 in 3D (the sizes measured in docs/jamming.md); ``seeds`` overrides the
    seeds, ``n`` the bubble count ({dim: n} or one int), ``workers`` the local processes
    (default: the cores), ``scheduler`` a Dask scheduler address for the sweeps and the
    measures, ``ftol`` the relaxation's force target (F0), ``max_steps`` its FIRE step budget
    per point (raise it to recover the unconverged points nearest φ_J)."""
    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = CONFIGS["quick" if quick else "full"]
    seeds = [int(s) for s in (seeds if seeds is not None else cfg["seeds"])]
    if not seeds:
        raise ValueError("seeds: give at least one seed")
    dims = tuple(int(d) for d in dims)
    bad = [d for d in dims if d not in (2, 3)]
    if bad or not dims:
        raise ValueError(f"dims: each must be 2 or 3 (got {list(dims)})")
    max_steps = check_max_steps(max_steps)
    nw = int(workers) if workers else (os.cpu_count() or 1)
    summary = {"study": "jamming", "quick": bool(quick), "seeds": seeds, "dims": {},
               "protocol": {"radius": RADIUS, "placement": "uniform at phi", "stages": [],
                            "relax_ftol": ftol, "relax_max_steps": max_steps,
                            "gstar_omega": list(OMEGA)},
               "commands": {}}
    for dim in dims:
        nd = int(n.get(dim, cfg["n"][dim]) if isinstance(n, dict) else (n or cfg["n"][dim]))
        base = point_scene(dim, nd)
        droot = out / f"{dim}d"
        cmd1 = _sweep(droot / "coarse", base, {"seed": seeds, "phi": cfg["coarse"][dim]},
                      workers=nw, scheduler=scheduler)
        _measure_all(droot / "coarse" / "sweep", nw, scheduler, ftol, max_steps)
        first = ja.analyse_jamming(ja.load_points(droot / "coarse" / "sweep"), dim)
        phij = {}
        for s in seeds:
            v = (first.get("per_seed", {}).get(str(s)) or {}).get("phi_j_pressure", {})
            phij[s] = v.get("value") if v else None
        fallback = (first.get("phi_j") or {}).get("pressure", {}).get("value")
        fallback = fallback if fallback is not None else ja.LITERATURE["phi_j"][dim]
        phij = {s: (v if v is not None else fallback) for s, v in phij.items()}
        cmd2 = _sweep(droot / "fine", base, _fine_grid(cfg, seeds, phij), workers=nw,
                      scheduler=scheduler)
        _measure_all(droot / "fine" / "sweep", nw, scheduler, ftol, max_steps)
        pts = ja.load_points(droot / "coarse" / "sweep", droot / "fine" / "sweep")
        res = ja.analyse_jamming(pts, dim)
        res["phi_j_first_pass"] = {str(s): v for s, v in phij.items()}
        (out / f"points_{dim}d.csv").write_text(ja.points_csv(res["points"]))
        summary["dims"][str(dim)] = res
        summary["commands"][str(dim)] = [" ".join(cmd1[1:]), " ".join(cmd2[1:])]
    summary["wall_s"] = time.time() - t0
    (out / "summary.json").write_text(json.dumps(_clean(summary), indent=1))
    return _clean(summary)


def analyse_study(out_dir, *, dims=(2, 3), **fit) -> dict:
    """Re-run the analysis on the sweeps a :func:`jamming_study` wrote into ``out_dir``
    (nothing is simulated); ``fit``: the options of
    :func:`foamlab.analysis.jamming.analyse_jamming` (``window``, ``dmin``, ``dmax``)."""
    out = Path(out_dir)
    res = {}
    for dim in dims:
        folders = [out / f"{dim}d" / k / "sweep" for k in ("coarse", "fine")]
        folders = [f for f in folders if (f / "sweep.json").is_file()]
        if folders:
            res[str(dim)] = ja.analyse_jamming(ja.load_points(*folders), dim, **fit)
    return _clean(res)


FIT_ROWS = [("phi_j", "pressure"), ("phi_j", "z"), ("exponents", "pressure"),
            ("exponents", "z_excess"), ("exponents", "g0"), ("exponents", "z_excess_from_z_fit"),
            ("exponents", "z_excess_vs_p"), ("exponents", "g0_vs_p")]


def fits_csv(dims_summary: dict) -> str:
    """One row per fitted quantity and dimension: ``dim, group, quantity, value, stderr,
    n_points, window_lo, window_hi, literature`` (docs/jamming.md)."""
    lines = ["dim,group,quantity,value,stderr,n_points,window_lo,window_hi,literature"]
    for d, res in dims_summary.items():
        lit = res.get("literature", {})
        for grp, q in FIT_ROWS:
            f = (res.get(grp) or {}).get(q) or {}
            want = lit.get("phi_j") if grp == "phi_j" else lit.get(
                {"z_excess_from_z_fit": "z_excess", "z_excess_vs_p": "z_excess",
                 "g0_vs_p": "g0"}.get(q, q))
            w = f.get("window") or [None, None]
            cells = [d, grp, q, f.get("value"), f.get("stderr"),
                     f.get("n_points", f.get("n_seeds")), w[0], w[1], want]
            lines.append(",".join("" if c is None else f"{c:.6g}" if isinstance(c, float)
                                  else str(c) for c in cells))
    return "\n".join(lines) + "\n"


def _clean(o):
    """JSON-able: numpy scalars to Python, non-finite floats to None."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if np.isfinite(v) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o
