"""``foamlab accuracy SCENE --out DIR``: a work–precision study of a scene
(:mod:`foamlab.studies.accuracy`), written as accuracy.csv, accuracy.html and accuracy.json."""

from __future__ import annotations

import json
import math
import sys

from ..studies.accuracy import (
    DEFAULT_DTS,
    DEFAULT_REF_TOL,
    DEFAULT_TOLS,
    accuracy_study,
    write_csv,
    write_figure,
)
from .common import _fail, scene_and_out


def _float_list(text: str, option: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ValueError(f"{option}: give at least one value")
    if any(not (math.isfinite(v) and v > 0) for v in vals):
        raise ValueError(f"{option}: every value must be a positive number, got {text!r}")
    return vals


def cmd_accuracy(args) -> int:
    try:
        tols = _float_list(args.tols, "--tols")
        dts = _float_list(args.dts, "--dts") if args.dts.strip() else []
        ref_tol = _float_list(args.ref_tol, "--ref-tol")
        if len(ref_tol) != 1:
            raise ValueError("--ref-tol: give one value")
        eps = _float_list(args.epsilons, "--epsilons") if args.epsilons else None
        if ref_tol[0] >= min(tols):
            raise ValueError("--ref-tol: must be tighter than every value of --tols")
    except ValueError as exc:
        return _fail(str(exc))
    scene, out = scene_and_out(args)
    if scene is None:
        return 2

    def report(d):
        if not args.quiet:
            print(f"[{d['done']}/{d['total']}] {d['label']}", file=sys.stderr, flush=True)

    try:
        rows = accuracy_study(scene, tols, dts, ref_tol[0], eps, report, prepare=args.prepare)
    except ValueError as exc:
        return _fail(str(exc))
    except RuntimeError as exc:
        return _fail(str(exc), 1)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "accuracy.csv")
    write_figure(rows, out / "accuracy.html", f"{scene.name}: error vs wall time")
    (out / "accuracy.json").write_text(json.dumps(
        {"scene": scene.model_dump(mode="json"), "ref_tol": ref_tol[0], "rows": rows},
        indent=1, default=str))
    if not args.quiet:
        for r in rows:
            print(f"{r['method']:5s} tol={r['tol'] or '':<8} dt={r['dt'] or '':<6} "
                  f"eps={r['epsilon']:<7g} {r['wall_s']:8.2f} s  steps={r['steps']}  "
                  f"err R={r['err_mean_R']:.2e} N={r['err_N']:.2e} z={r['err_z']:.2e} "
                  f"{r['note']}")
        print(f"results in {out}")
    return 0


def register(subparsers) -> None:
    """Add ``foamlab accuracy`` to the CLI."""
    a = subparsers.add_parser("accuracy", help="work–precision study of a scene "
                              "(error vs wall time for pc2 tolerances and euler steps)")
    a.add_argument("scene", nargs="?", help="scene JSON file")
    a.add_argument("--preset", help="study a named preset instead of a file")
    a.add_argument("--out", required=True, help="output folder")
    a.add_argument("--tols", default=",".join(f"{t:g}" for t in DEFAULT_TOLS),
                   help="pc2 tolerances, comma-separated")
    a.add_argument("--dts", default=",".join(f"{d:g}" for d in DEFAULT_DTS),
                   help="euler step sizes (mechanical time), comma-separated; '' for none")
    a.add_argument("--ref-tol", default=f"{DEFAULT_REF_TOL:g}", help="reference pc2 tolerance")
    a.add_argument("--epsilons", default=None,
                   help="coarsening rates to compare with the smallest (quasistatic error)")
    a.add_argument("--prepare", choices=("shared", "each"), default="shared",
                   help="run the preparation stages once (default) or in every run")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_accuracy)
