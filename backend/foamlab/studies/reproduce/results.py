"""``DIR/summary.json`` of ``foamlab reproduce`` and its figures, from the finished sweeps:
the analyses (:func:`foamlab.analysis.analyse_runs` per sweep), the jamming study, the
claims (:mod:`.claims`) and the run parameters (docs/reproduction.md lists every key)."""

from __future__ import annotations

import time
from pathlib import Path

from .claims import build_claims
from .figures import collect_runs, figure_specs, jamming_specs, render
from .table import claims_markdown

SCHEMA = 1


def _points(folder: Path, method: str | None = None) -> list[Path]:
    import json

    out = []
    for p in sorted((folder / "points").glob("*")):
        if not (p / "summary.json").is_file():
            continue
        if method is not None:
            scene = json.loads((p / "scene.json").read_text())
            if (scene.get("integrator") or {}).get("method", "pc2") != method:
                continue
        out.append(p)
    return out


def _analyse(paths: list[Path], by: str = "phi", phi_c: float | None = None) -> dict:
    if not paths:
        return {"value": None, "reason": "no finished point"}
    try:
        from foamlab.analysis import analyse_runs
    except ImportError as exc:  # pragma: no cover - the package ships foamlab.analysis
        return {"value": None, "reason": f"foamlab.analysis not available ({exc})"}
    try:
        return analyse_runs(paths, by=by, phi_c=phi_c)
    except Exception as exc:  # noqa: BLE001 - one sweep's analysis failing is its entry's
        return {"value": None, "reason": f"analysis failed: {type(exc).__name__}: {exc}"}


def analyses_of(out: Path, plan) -> dict:
    """Analyses by name: one per sweep (``quasistatic`` one per method), and combined ones:
    ``all_phi`` (main + fine: the τc divergence over every φ) and ``mechanics`` (main +
    gstar: G*, τr and its collapse) where those sweeps exist."""
    names = {s.name for s in plan}
    sw = {s.name: out / "sweeps" / s.name for s in plan}
    res: dict = {}
    for s in plan:
        if s.name == "quasistatic":
            for m in s.grid.get("integrator.method", []):
                res[f"quasistatic.{m}"] = _analyse(_points(sw[s.name], m))
        else:
            res[s.name] = _analyse(_points(sw[s.name]))
    if "fine" in names:
        res["all_phi"] = _analyse(_points(sw["main"]) + _points(sw["fine"]))
    if "gstar" in names:
        res["mechanics"] = _analyse(_points(sw["main"]) + _points(sw["gstar"]))
    _collapse_phi_c(res, sw)
    return res


def _phi_c(an: dict) -> tuple[float | None, str | None]:
    div = ((an or {}).get("across") or {}).get("tau_c_divergence") or {}
    for crit, label in (("R2", "<R>/R_in = 2"), ("N_half", "N = N0/2")):
        v = ((div.get(crit) or {}).get("phi_c") or {}).get("value")
        if v is not None:
            return v, label
    return None, None


def _collapse_phi_c(res: dict, sw: dict) -> None:
    """The τr collapse takes Δφ = φ − φc with the φc of the τc fit over the most φ
    (``all_phi`` where it exists, else ``main``; the ⟨R⟩/R_in = 2 criterion, else N = N0/2
    when that one has no fit): the collapse's analysis is redone with that φc when its own
    differs or is missing, and ``across.tau_r_collapse.phi_c_source`` says which."""
    div_key = "all_phi" if "all_phi" in res else "main"
    col_key = "mechanics" if "mechanics" in res else "main"
    pc, label = _phi_c(res.get(div_key))
    if pc is None:
        return
    own, own_label = _phi_c(res.get(col_key))
    if div_key == col_key and own_label == "<R>/R_in = 2":
        return  # the collapse already used this φc
    paths = _points(sw["main"]) + (_points(sw["gstar"]) if col_key == "mechanics" else [])
    redone = _analyse(paths, phi_c=pc)
    col = (redone.get("across") or {}).get("tau_r_collapse")
    if isinstance(col, dict):
        col["phi_c_source"] = f"the τc fit of the {div_key!r} analysis ({label} criterion)"
        res[col_key] = redone


def _jamming(out: Path, mode: str, workers, scheduler, say, run: bool = True) -> dict:
    if mode == "tiny":
        return {"skipped": "the tiny test study runs no jamming study"}
    try:
        from foamlab.studies.jamming import jamming_study
    except ImportError as exc:
        return {"skipped": f"the jamming study is not available ({exc})"}
    done = out / "jamming" / "summary.json"
    if done.is_file():  # a finished jamming study of this plan (--force removes it): reuse
        import json

        try:
            prev = json.loads(done.read_text())
        except ValueError:
            prev = None
        if isinstance(prev, dict) and prev.get("quick") == (mode != "full") and prev.get("dims"):
            say("jamming study: already done (jamming/summary.json)")
            prev["reused"] = True
            return prev
    if not run:
        return {"skipped": "not run yet (a report on the points finished so far)"}
    say("jamming study" + (" (quick)" if mode == "quick" else ""))
    t0 = time.perf_counter()
    try:
        res = jamming_study(out / "jamming", quick=mode != "full", workers=workers,
                            scheduler=scheduler)
    except Exception as exc:  # noqa: BLE001 - reported in the summary, the rest still written
        return {"error": f"{type(exc).__name__}: {exc}"}
    if isinstance(res, dict):
        res.setdefault("wall_s", time.perf_counter() - t0)
    return res


def parameters(plan, mode: str, workers, scheduler) -> dict:
    from foamlab.provenance import provenance

    sweeps = []
    for s in plan:
        b = s.base
        until = b["stages"][-1].get("until") or {}
        sweeps.append({
            "name": s.name, "purpose": s.purpose, "grid": s.grid,
            "points": _count(s.grid), "n": b["n"], "dim": b["dim"],
            "epsilon": b["physics"]["epsilon"], "integrator": b["integrator"],
            "phi": s.grid.get("phi"), "seeds": s.grid.get("seed", [b["seed"]]),
            "until": until, "gstar_ages": ((b.get("probes") or {}).get("gstar") or {}).get(
                "at_t_star"), "protocol": [st.get("effects") for st in b["stages"]],
            "compress": b["stages"][0].get("compress"), "radius": b["radius"]})
    return {"mode": mode, "sweeps": sweeps, "workers": workers, "scheduler": scheduler,
            "versions": provenance()}


def _count(grid: dict) -> int:
    from foamlab.studies.sweep import count_points

    return count_points(grid)


def _timing(tables: dict, extra: dict) -> dict:
    out = dict(extra)
    per = {}
    for name, rows in tables.items():
        walls = [r.get("wall_s") for r in rows if isinstance(r.get("wall_s"), int | float)]
        per[name] = {"points": len(rows), "wall_s_total": sum(walls),
                     "wall_s_mean": sum(walls) / len(walls) if walls else None,
                     "wall_s_max": max(walls) if walls else None}
    out["per_sweep"] = per
    return out


def quasistatic_comparison(analyses: dict, runs: list[dict]) -> dict:
    """The ε = 1e-3 runs beside the quasistatic limit at the same N and seed, per φ: α,
    τc (N = N0/2), the smallest z and when z first falls below z_c, and ⟨R⟩/R_in and N at
    the end; null where the sweep is not part of the plan (quick mode)."""
    import math

    if "quasistatic.pc2" not in analyses:
        return {"value": None, "reason": "the quasistatic sweep runs in full mode only"}
    out: dict = {"rows": []}
    by = {}
    for method in ("pc2", "quasistatic"):
        for g in (analyses.get(f"quasistatic.{method}") or {}).get("groups", []):
            by.setdefault(g["key"], {})[method] = {
                "alpha": g["alpha"].get("value"), "alpha_stderr": g["alpha"].get("stderr"),
                "tau_c_N_half": (g["tau_c"].get("N_half") or {}).get("value"),
                "z_min": (g["z"].get("z_min") or {}).get("value"),
                "z_first_below": (g["z"].get("first_below") or {}).get("value")}
    for r in runs:
        if r["sweep"] != "quasistatic":
            continue
        s = r["series"]
        row = by.setdefault(r["phi"], {}).setdefault(r["method"], {})
        if len(s.get("t_star", [])):
            row["t_star_end"] = float(s["t_star"][-1])
            row["R_over_R_in_end"] = float(s["mean_R_over_R_in"][-1])
            row["N_end"] = float(s["N"][-1])
    for phi in sorted(by):
        a, b = by[phi].get("pc2", {}), by[phi].get("quasistatic", {})
        ra, rb = a.get("R_over_R_in_end"), b.get("R_over_R_in_end")
        out["rows"].append({"phi": phi, "explicit": a, "quasistatic": b,
                            "R_end_ratio": ra / rb if ra and rb and math.isfinite(ra / rb)
                            else None})
    out["reason"] = None
    return out


def write_results(out: Path, mode: str, plan, tables: dict, *, workers=None, scheduler=None,
                  say=lambda m: None, timing: dict | None = None, png: bool = True,
                  partial: dict | None = None) -> dict:
    """Analyse, run the jamming study, build the claims and figures, and write
    ``out/summary.json``; returns the summary. ``partial`` (``--report-only``: points not
    finished per sweep) reports on what is finished: the jamming study is reused when done
    and not run otherwise, and the summary says ``partial``."""
    from foamlab.io.rundir import dumps

    t0 = time.perf_counter()
    say("analysis")
    analyses = analyses_of(out, plan)
    t_an = time.perf_counter() - t0
    jam = _jamming(out, mode, workers, scheduler, say, run=partial is None)
    runs = collect_runs({s.name: out / "sweeps" / s.name for s in plan})
    claims = build_claims(analyses, runs, jam, mode)
    say("figures")
    t1 = time.perf_counter()
    fig_an = dict(analyses.get("mechanics") or analyses.get("main") or {})
    div_an = analyses.get("all_phi") or analyses.get("main") or {}
    fig_an["across"] = {**(fig_an.get("across") or {}), "tau_c_divergence":
                        (div_an.get("across") or {}).get("tau_c_divergence")}
    specs = figure_specs(runs, fig_an) + jamming_specs(jam, out / "jamming")
    figs = render(specs, out / "figures", png=png, png_prefix="reproduce-")
    if figs.get("png_note"):
        say(figs["png_note"])
    t_fig = time.perf_counter() - t1
    sweeps = {}
    for s in plan:
        rows = tables.get(s.name, [])
        sweeps[s.name] = {"folder": f"sweeps/{s.name}", "points": len(rows),
                          "completed": sum(r["status"] == "completed" for r in rows),
                          "failed": [r["label"] for r in rows
                                     if r["status"] not in ("completed", "not run")],
                          "not_run": sum(r["status"] == "not run" for r in rows)}
    summary = {
        "schema": SCHEMA, "kind": "reproduce", "mode": mode,
        "paper": "Khakalo, Baumgarten, Tighe, Puisto: Coarsening and mechanics in the bubble "
                 "model for wet foams, Phys. Rev. E 98, 012607 (2018)",
        "parameters": parameters(plan, mode, workers, scheduler),
        "sweeps": sweeps, "analysis": analyses, "jamming": jam, "claims": claims,
        "quasistatic_comparison": quasistatic_comparison(analyses, runs),
        "claims_agree": {"true": sum(c["agree"] is True for c in claims),
                         "false": sum(c["agree"] is False for c in claims),
                         "null": sum(c["agree"] is None for c in claims)},
        "figures": {**figs, "folder": "figures"},
        "partial": None if partial is None else
        {"points_not_finished": dict(partial), "total": sum(partial.values())},
        "timing": _timing(tables, {**(timing or {}), "analysis_wall_s": t_an,
                                   "figures_wall_s": t_fig}),
    }
    (out / "summary.json").write_text(dumps(summary, indent=1))
    (out / "claims.json").write_text(dumps(claims_document(summary), indent=1))
    (out / "claims.md").write_text(claims_markdown(claims))
    return summary


def claims_document(summary: dict) -> dict:
    """``claims.json``: the small part of the summary (the claims, their counts, the run
    parameters without the grids' base scenes, the timing), for reports and the docs."""
    params = {k: v for k, v in summary["parameters"].items()}
    return {"schema": SCHEMA, "kind": "reproduce-claims", "mode": summary["mode"],
            "paper": summary["paper"], "claims": summary["claims"],
            "claims_agree": summary["claims_agree"], "parameters": params,
            "sweeps": summary["sweeps"], "timing": summary["timing"],
            "jamming_wall_s": (summary.get("jamming") or {}).get("wall_s"),
            "partial": summary.get("partial")}
