"""``python -m foamlab.studies.jamming OUT [--quick] ...``: run the jamming study into OUT
(or, with ``--analyse-only``, re-fit the sweeps already there) and print its table; with
``--data DIR`` also write the small files docs/jamming.md draws from (``points_2d.csv``,
``points_3d.csv``, ``fits.csv``, ``summary.json`` without the points)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ...analysis import jamming as ja
from .measure import MAX_STEPS
from .study import _clean, analyse_study, fits_csv, jamming_study


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foamlab.studies.jamming")
    ap.add_argument("out", help="output folder (the sweeps, summary.json)")
    ap.add_argument("--quick", action="store_true", help="N = 200, 3 seeds, fewer phi "
                    "(default: N = 1000 in 2D, 500 in 3D)")
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--n2", type=int, default=None, help="bubbles in 2D")
    ap.add_argument("--n3", type=int, default=None, help="bubbles in 3D")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None, help="Dask scheduler tcp://HOST:PORT")
    ap.add_argument("--ftol", type=float, default=1e-10, help="relaxation force target, F0")
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS,
                    help="FIRE step budget of each point's relaxation")
    ap.add_argument("--analyse-only", action="store_true",
                    help="re-fit the sweeps already in OUT; simulate nothing")
    ap.add_argument("--dmin", type=float, default=ja.FIT_DMIN, help="smallest dphi fitted")
    ap.add_argument("--dmax", type=float, default=ja.FIT_DMAX, help="largest dphi fitted")
    ap.add_argument("--window", type=float, default=ja.P_WINDOW,
                    help="phi window of the linear p fit")
    ap.add_argument("--data", default=None, help="also write the small CSV/JSON files here")
    a = ap.parse_args(argv)
    if any(d not in (2, 3) for d in a.dims):
        print(f"jamming: --dims: each must be 2 or 3 (got {a.dims})", file=sys.stderr)
        return 2
    if a.max_steps < 1:
        print(f"jamming: --max-steps: must be >= 1 (got {a.max_steps})", file=sys.stderr)
        return 2
    fit = {"window": a.window, "dmin": a.dmin, "dmax": a.dmax}
    if a.analyse_only:
        dims = analyse_study(a.out, dims=a.dims, **fit)
        if not dims:
            print(f"jamming: {a.out}: no jamming sweeps found", file=sys.stderr)
            return 2
        summary = {"study": "jamming", "dims": dims, "fit": fit}
    else:
        n = {d: v for d, v in ((2, a.n2), (3, a.n3)) if v}
        summary = jamming_study(a.out, quick=a.quick, dims=a.dims, seeds=a.seeds,
                                workers=a.workers, scheduler=a.scheduler, n=n or None,
                                ftol=a.ftol, max_steps=a.max_steps)
        if fit != {"window": ja.P_WINDOW, "dmin": ja.FIT_DMIN, "dmax": ja.FIT_DMAX}:
            summary["dims"] = analyse_study(a.out, dims=a.dims, **fit)
    table = fits_csv(summary["dims"])
    sys.stdout.write(table)
    if a.data:
        d = Path(a.data)
        d.mkdir(parents=True, exist_ok=True)
        (d / "fits.csv").write_text(table)
        for dim, res in summary["dims"].items():
            (d / f"points_{dim}d.csv").write_text(ja.points_csv(res["points"]))
        small = _clean({k: v for k, v in summary.items() if k != "dims"})
        small["dims"] = {k: {q: v for q, v in r.items() if q != "points"}
                         for k, r in summary["dims"].items()}
        (d / "summary.json").write_text(json.dumps(small, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
