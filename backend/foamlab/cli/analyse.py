"""``foamlab analyse PATH [--json]``: the analysis (:mod:`foamlab.analysis`) of a run folder
(``foamlab run --out``), a sweep folder (``foamlab sweep --out``) or a folder of run folders:
a short text summary, or
the whole analysis as JSON (docs/analysis.md). Exit 2 for a folder that is neither."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import _fail


def _pm(q: dict | None, fmt: str = ".3g") -> str:
    if not isinstance(q, dict) or q.get("value") is None:
        why = (q or {}).get("reason") if isinstance(q, dict) else None
        return "—" + (f" ({why})" if why else "")
    e = q.get("stderr")
    return f"{q['value']:{fmt}}" + (f" ± {e:{fmt}}" if e is not None else "")


def _run_text(a: dict) -> list[str]:
    al = a["alpha"]
    win = al.get("window")
    lines = [f"run {a['name']}  (D = {a['dim']}, φ = {a['phi']}, seed {a['seed']}, "
             f"N {a['n_initial']:g} → {a['n_final']:g}, t* up to {a['t_star_end']:.4g})"
             if a.get("n_initial") is not None else f"run {a['name']} (no rows)"]
    lines.append(f"  α            {_pm(al)}"
                 + (f"   window t* ∈ [{win[0]:.3g}, {win[1]:.3g}], {al['n_points']} rows"
                    if win and al.get("value") is not None else ""))
    c = a["consistency"]
    if al.get("value") is not None:
        lines.append(f"  α' (⟨A⟩)     {_pm(c['alpha_A'])}   ratio α'/α {_pm(c['ratio_A'])}")
        lines.append(f"  α'' (N)      {_pm(c['alpha_N'])}   ratio α''/α {_pm(c['ratio_N'])}")
    tc = a["tau_c"]
    lines.append(f"  τc           ⟨R⟩/R_in = 2: {_pm(tc['R2'], '.4g')};  N = N0/2: "
                 f"{_pm(tc['N_half'], '.4g')}")
    z = a["z"]
    if z.get("reason") is None:
        fb = z["first_below"]
        lines.append(f"  z            min {z['z_min']:.3f} (z_c = {z['z_c']:g}); "
                     + (f"first below z_c at t* = {fb:.4g}, "
                        f"{'returns above' if z['returns_above'] else 'stays below'}"
                        if fb is not None else "never below z_c"))
    ks = a["radius_pdf"]["ks"]
    lines.append(f"  PDF collapse KS distance (max over ages in window) {_pm(ks)}")
    tr = a["tau_r"]
    ex = tr["excluded"]
    lines.append(f"  τr           {ex['used']} of {ex['total']} spectra used "
                 f"(excluded: {ex['not_converged']} not converged, {ex['unjammed']} unjammed, "
                 f"{ex['shear_unstable']} shear-unstable, {ex['no_crossing']} no crossing); "
                 f"τr ∝ t*^s, s = {_pm(tr['age_exponent'])}")
    return lines


def _runs_text(a: dict) -> list[str]:
    by = a["by"]
    lines = [f"{a['kind']} {a.get('path') or ''}: {a['n_runs']} runs in "
             f"{len(a['groups'])} groups by {by}"]
    lines.append(f"  {by:>10}  runs  {'α':>16}  {'τc (R=2R_in)':>18}  {'τc (N0/2)':>18}  "
                 "z<z_c")
    for g in a["groups"]:
        lines.append(f"  {g['key']!s:>10}  {g['n_runs']:>4}  {_pm(g['alpha']):>16}  "
                     f"{_pm(g['tau_c']['R2'], '.4g'):>18}  "
                     f"{_pm(g['tau_c']['N_half'], '.4g'):>18}  "
                     f"{g['z']['runs_below']}/{g['n_runs']}")
    if a.get("unfinished"):
        lines.append(f"  not analysed (not finished): {', '.join(a['unfinished'])}")
    mixed = sorted({f for g in a["groups"] for f in g.get("differs_in", [])})
    if mixed:
        lines.append(f"  note: runs within a group also differ in {', '.join(mixed)} "
                     f"(combined as if seeds; --by picks another field)")
    ac = a["across"]
    for crit, f in (ac.get("tau_c_divergence") or {}).items():
        if f["phi_c"]["value"] is None:
            lines.append(f"  τc ∝ (φ − φc)^(−β) [{crit}]: — ({f['reason']})")
        else:
            lines.append(f"  τc ∝ (φ − φc)^(−β) [{crit}]: φc = {_pm(f['phi_c'], '.4g')}, "
                         f"β = {_pm(f['beta'])}, {f['n_points']} groups")
    col = ac.get("tau_r_collapse")
    if col is not None:
        boot = (col.get("bootstrap") or {}).get("stderr")
        lines.append(f"  τr collapse exponent a = {_pm(col)}"
                     + (f" (bootstrap over runs ± {boot:.2g})" if boot is not None else ""))
    return lines


def cmd_analyse(args) -> int:
    from ..analysis import RunFolderError, analyse_folder
    from ..io.rundir import dumps

    opts = {"by": args.by} if args.by else {}
    try:
        a = analyse_folder(Path(args.path), **opts)
    except RunFolderError as exc:
        return _fail(str(exc))
    if args.json:
        sys.stdout.write(dumps(a, indent=1) + "\n")
    else:
        print("\n".join(_run_text(a) if a["kind"] == "run" else _runs_text(a)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("analyse", help="the analysis of a run or sweep folder (α, τc, z, ...)",
                       description="Analyse a run folder (foamlab run --out) or a sweep folder "
                                   "(foamlab sweep --out): α with its window, the consistency "
                                   "exponents, τc, z against z_c, the radius PDF's collapse, "
                                   "τr; for a sweep the seeds combined per group and the fits "
                                   "across groups (docs/analysis.md).")
    p.add_argument("path", help="a run folder, a sweep folder, or a folder of run folders "
                                "(its finished runs)")
    p.add_argument("--json", action="store_true", help="print the whole analysis as JSON")
    p.add_argument("--by", help="sweep or folder of runs: the scene field to group the runs "
                                "by (default phi if the grid has it)")
    p.set_defaults(func=cmd_analyse)
