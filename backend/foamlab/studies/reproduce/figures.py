"""The figures of ``foamlab reproduce``: their data drawn from the study's run folders
(:func:`figure_specs`, small JSON files), and the figures drawn from those data alone
(:func:`render`): offline HTML with Plotly (plotly.js from the installed plotly package,
written once beside the pages) and PNG where a headless Chromium is found (playwright and
``/usr/bin/chromium``, or ``FOAMLAB_CHROMIUM``; otherwise PNG is skipped with a message).

Redraw from data files alone (e.g. the committed ones of the quick run)::

    python -m foamlab.studies.reproduce.redraw DATA_DIR --out OUT_DIR [--png-prefix P]

The jamming study's figures (:func:`jamming_specs`: z − z_c, p and ⟨G0⟩ against Δφ, 2D and
3D, log–log with the fitted lines) come from ``summary["jamming"]`` in ``foamlab reproduce``,
or from a jamming data folder (``summary.json`` and ``points_<D>d.csv``, as
``python -m foamlab.studies.jamming OUT --data DIR`` writes them)::

    python -m foamlab.studies.reproduce.redraw --jamming DATA_DIR --out OUT_DIR

A spec is ``{"name", "title", "caption", "x": {"title", "log", "exponentformat", "dtick"},
"y": {...}, "traces": [{"name", "x", "y", "mode", "dash", "color", "symbol", "size", "group",
"legend", "hover"}]}``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np

FIGURES = ("radius", "number", "area", "coordination", "coordination_fine", "tau_c",
           "radius_pdf", "gstar", "tau_r", "tau_r_collapse")
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf", "#393b79", "#637939")
JAMMING_FIGURES = ("jamming_z", "jamming_p", "jamming_g0")
DIM_COLORS = {2: "#1f77b4", 3: "#d62728"}
MAX_SERIES_POINTS = 160
PAPER_PHI_C = 0.873
PAPER_COLLAPSE = 0.55
GSTAR_PHI = 0.878


def _finite(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _thin(t: np.ndarray, *cols: np.ndarray, n: int = MAX_SERIES_POINTS):
    """Rows at about ``n`` log-spaced ages (t* > 0), for small data files."""
    keep = np.flatnonzero(t > 0)
    if keep.size > n:
        target = np.geomspace(t[keep[0]], t[keep[-1]], n)
        keep = np.unique(keep[np.searchsorted(t[keep], target).clip(0, keep.size - 1)])
    return [[_finite(x) for x in c[keep]] for c in (t, *cols)]


def collect_runs(sweep_dirs: dict[str, Path]) -> list[dict]:
    """One record per completed point of the sweeps: sweep, phi, seed, method, dim, and its
    series, radius PDFs and G* spectra (as the run folder holds them)."""
    from foamlab.io.rundir import RunFolder, RunFolderError

    runs = []
    for sweep, folder in sweep_dirs.items():
        for point in sorted((folder / "points").glob("*")):
            if not (point / "summary.json").is_file():
                continue
            try:
                rf = RunFolder(point)
                scene, summary, series = rf.scene(), rf.summary(), rf.series()
                gstar, pdfs = rf.gstar(), rf.radius_pdfs()
            except (RunFolderError, OSError, ValueError):
                continue
            if not summary.get("ok"):
                continue
            runs.append({"sweep": sweep, "phi": float(scene["phi"]), "seed": scene["seed"],
                         "dim": scene.get("dim", 2), "n0": scene["n"],
                         "method": (scene.get("integrator") or {}).get("method", "pc2"),
                         "series": series, "gstar": gstar or [], "pdfs": pdfs or []})
    return runs


def _colors(phis) -> dict[float, str]:
    return {p: PALETTE[i % len(PALETTE)] for i, p in enumerate(sorted(set(phis)))}


def _series_figure(name, title, caption, runs, col, ylabel, *, log_y=True, lines=None,
                   all_rattlers_gap=False):
    col_of = _colors(r["phi"] for r in runs)
    traces, shown = [], set()
    for r in sorted(runs, key=lambda r: (r["phi"], r["seed"])):
        s = r["series"]
        if col not in s or "t_star" not in s:
            continue
        y = np.asarray(s[col], dtype=float)
        if all_rattlers_gap and "rattler_fraction" in s:  # z undefined: no force network
            y = np.where(np.asarray(s["rattler_fraction"], dtype=float) >= 1.0, np.nan, y)
        t, y = _thin(np.asarray(s["t_star"]), y)
        traces.append({"name": f"φ = {r['phi']:g}", "x": t, "y": y, "mode": "lines",
                       "color": col_of[r["phi"]], "group": f"{r['phi']:g}",
                       "legend": r["phi"] not in shown, "hover": f"seed {r['seed']}"})
        shown.add(r["phi"])
    traces += lines or []
    return {"name": name, "title": title, "caption": caption,
            "x": {"title": "t*", "log": True}, "y": {"title": ylabel, "log": log_y},
            "traces": traces}


def _fit_lines(run_analyses: list[dict], key: str, colors) -> list[dict]:
    """Dashed power laws over the fit windows of the runs' analyses: ``key`` is ``alpha``
    (⟨R⟩/R_in), ``alpha_A`` (⟨A⟩) or ``alpha_N`` (N)."""
    out = []
    for a in run_analyses:
        fit = a.get("alpha") if key == "alpha" else (a.get("consistency") or {}).get(key)
        if not isinstance(fit, dict) or fit.get("value") is None:
            continue
        win, pre = fit.get("window"), fit.get("prefactor")
        if not win or pre is None or a.get("phi") is None:
            continue
        slope = fit.get("slope_N", fit["value"]) if key == "alpha_N" else fit["value"]
        t = np.geomspace(win[0], win[1], 20)
        phi = float(a["phi"])
        out.append({"name": f"fit φ = {phi:g}, seed {a.get('seed')}: slope {slope:.3f}",
                    "x": t.tolist(), "y": (pre * t ** slope).tolist(), "mode": "lines",
                    "dash": "dash", "color": colors.get(phi, "#000"), "group": f"{phi:g}",
                    "legend": False, "hover": f"window {win[0]:.3g}-{win[1]:.3g}"})
    return out


def _tau_points(runs, dim_default=2):
    """τc per run by both criteria (⟨R⟩/R_in = 2; N = N0/2), linear between rows."""
    from foamlab.studies.sweep import t_star_at_ratio

    out = []
    for r in runs:
        s = r["series"]
        t = np.asarray(s.get("t_star", []))
        rows = [{"t_star": a, "mean_R_over_R_in": b}
                for a, b in zip(t, s.get("mean_R_over_R_in", []), strict=False)]
        tr = t_star_at_ratio(rows, 2.0)
        n = np.asarray(s.get("N", []), dtype=float)
        tn = None
        if n.size and n[0] > 0:
            below = np.flatnonzero(n <= n[0] / 2)
            if below.size:
                k = below[0]
                tn = float(t[k]) if k == 0 else float(
                    t[k - 1] + (n[0] / 2 - n[k - 1]) * (t[k] - t[k - 1]) / (n[k] - n[k - 1]))
        out.append((r["phi"], r["seed"], tr, tn))
    return out


def figure_specs(runs: list[dict], analysis: dict | None = None) -> list[dict]:
    """The figures' data from the study's runs and (when given) its analysis: the fitted
    windows, φc, β and the collapse exponent."""
    analysis = analysis or {}
    main = [r for r in runs if r["sweep"] in ("main", "gstar") and r["method"] == "pc2"]
    scan = [r for r in runs if r["sweep"] == "main"]
    colors = _colors(r["phi"] for r in main)
    ran = analysis.get("runs") or []
    specs = [
        _series_figure("radius", "⟨R⟩/R_in against t* per φ (dashed: α fits over their window)",
                       "Each line one seed; dashed lines the power law fitted over the window "
                       "the analysis chose.", scan, "mean_R_over_R_in", "⟨R⟩/R_in",
                       lines=_fit_lines(ran, "alpha", colors)),
        _series_figure("number", "Bubble count N against t*", "N ∝ t*^(−Dα) expected in the "
                       "scaling state.", scan, "N", "N", lines=_fit_lines(ran, "alpha_N", colors)),
        _series_figure("area", "Mean contact length ⟨A⟩ against t*", "⟨A⟩ ∝ t*^α expected in "
                       "the scaling state.", scan, "mean_A", "⟨A⟩ (box units)",
                       lines=_fit_lines(ran, "alpha_A", colors)),
    ]
    zc = 2 * (scan[0]["dim"] if scan else 2)
    for name, rs in (("coordination", scan),
                     ("coordination_fine", [r for r in runs if r["sweep"] == "fine"])):
        if not rs:
            continue
        f = _series_figure(name, f"Coordination z against t* (rattlers removed); z_c = {zc}"
                           + (" — fine scan" if name.endswith("fine") else ""),
                           "Dotted: z_c = 2D. Gaps: every bubble a rattler (no force "
                           "network, z undefined; the series column holds 0 there).", rs, "z",
                           "z", log_y=False, all_rattlers_gap=True)
        f["traces"].append({"name": f"z_c = {zc}", "x": [1e-2, 1e3], "y": [zc, zc],
                            "mode": "lines", "dash": "dot", "color": "#000", "legend": True})
        specs.append(f)
    # τc against φ − φc
    across = analysis.get("across") or {}
    div = across.get("tau_c_divergence") or {}
    fits_ok = {c: div[c] for c in ("R2", "N_half")
               if ((div.get(c) or {}).get("phi_c") or {}).get("value") is not None}
    first = fits_ok.get("R2") or fits_ok.get("N_half")
    phic = first["phi_c"]["value"] if first else None
    x0 = phic if phic is not None else PAPER_PHI_C
    pts = _tau_points([r for r in runs if r["sweep"] in ("main", "fine") and r["method"] == "pc2"])
    traces = []
    for k, crit, label, sym, col in ((2, "R2", "⟨R⟩/R_in = 2", "circle", PALETTE[0]),
                                     (3, "N_half", "N = N0/2", "square", PALETTE[1])):
        f = fits_ok.get(crit)
        pc = f["phi_c"]["value"] if f else x0  # each criterion against its own φc
        xs = [p[0] - pc for p in pts if p[k] is not None and p[0] > pc]
        ys = [p[k] for p in pts if p[k] is not None and p[0] > pc]
        traces.append({"name": f"τc by {label}", "x": xs, "y": ys, "mode": "markers",
                       "symbol": sym, "color": col, "legend": True})
        beta, amp = ((f or {}).get("beta") or {}).get("value"), (f or {}).get("amplitude")
        if f and beta is not None and amp and xs:
            d = np.geomspace(min(xs), max(xs), 30)
            traces.append({"name": f"fit ({label}): φc = {pc:.4f}, β = {beta:.2f}",
                           "x": d.tolist(), "y": (amp * d ** (-beta)).tolist(),
                           "mode": "lines", "dash": "dash", "color": col, "legend": True})
    specs.append({"name": "tau_c", "title": "τc against φ − φc" + (
                  " (φc of each criterion's fit)" if fits_ok else
                  f" (φc = {x0:.4f}, the paper's: no fit available)"),
                  "caption": "Points: each run; both criteria of the paper.",
                  "x": {"title": "φ − φc", "log": True}, "y": {"title": "τc (t*)", "log": True},
                  "traces": traces})
    # radius PDF: the last radius PDFs of seed 1 per φ
    traces = []
    for r in sorted(scan, key=lambda r: r["phi"]):
        if r["seed"] != min(x["seed"] for x in scan if x["phi"] == r["phi"]) or not r["pdfs"]:
            continue
        late = [p for p in r["pdfs"] if p.get("t_star", 0) > 0][-4:]
        for j, p in enumerate(late):
            e = np.asarray(p["edges"])
            traces.append({"name": f"φ = {r['phi']:g}", "x": ((e[1:] + e[:-1]) / 2).tolist(),
                           "y": [_finite(v) for v in p["density"]], "mode": "lines",
                           "color": colors.get(r["phi"], "#000"), "group": f"{r['phi']:g}",
                           "legend": j == 0, "hover": f"t* = {p['t_star']:.3g}"})
    specs.append({"name": "radius_pdf", "title": "PDF of R/⟨R⟩: the last four snapshots per φ",
                  "caption": "Collapse of the lines of one φ = a self-similar state.",
                  "x": {"title": "R/⟨R⟩", "log": False}, "y": {"title": "PDF", "log": False},
                  "traces": traces})
    # G* at φ = 0.878 (or the nearest φ probed)
    probed = sorted({r["phi"] for r in main if r["gstar"]})
    traces = []
    gphi = min(probed, key=lambda p: abs(p - GSTAR_PHI)) if probed else None
    if gphi is not None:
        run = next(r for r in sorted(main, key=lambda r: r["seed"])
                   if r["phi"] == gphi and r["gstar"])
        ages = [g for g in run["gstar"] if g.get("converged") and not g.get("unjammed")]
        for j, g in enumerate(ages):
            c = PALETTE[j % len(PALETTE)]
            for key, dash, lab in (("g_prime", None, "G′"), ("g_double_prime", "dash", "G″")):
                traces.append({"name": f"{lab} t* = {g['t_star']:.3g}", "x": g["omega_t_star"],
                               "y": g[key], "mode": "lines", "dash": dash, "color": c,
                               "legend": True})
    specs.append({"name": "gstar", "title": f"G′ (solid) and G″ (dashed) at several ages, "
                  f"φ = {gphi}, seed 1" if gphi is not None else "G*: no spectra",
                  "caption": "ω in units of 1/t*; excluded spectra (unconverged, unjammed) are "
                  "not drawn.", "x": {"title": "ω (1/t*)", "log": True},
                  "y": {"title": "G′, G″ (F0/box)", "log": True}, "traces": traces})
    # τr against age and the collapse
    coll = across.get("tau_r_collapse") or {}
    a = coll.get("value")
    a_used = a if a is not None else PAPER_COLLAPSE
    if coll.get("phi_c") is not None:
        x0 = coll["phi_c"]
    by_phi: dict[float, list] = {}
    for g in analysis.get("groups") or []:  # trusted τr (converged, jammed), in t* units
        if isinstance(g.get("key"), int | float):
            by_phi[float(g["key"])] = [(p["t_star"], p["tau_r"])
                                       for p in (g.get("tau_r") or {}).get("points", [])]
    if not by_phi:  # no analysis: the spectra's own τr (mechanical time)
        for r in main:
            for g in r["gstar"]:
                if g.get("converged") and not g.get("unjammed") and _finite(g.get("tau_r")):
                    by_phi.setdefault(r["phi"], []).append((g["t_star"], g["tau_r"]))
    tr, tc = [], []
    for phi in sorted(by_phi):
        pts = sorted(by_phi[phi])
        col = colors.get(phi, "#000")
        tr.append({"name": f"φ = {phi:g}", "x": [p[0] for p in pts], "y": [p[1] for p in pts],
                   "mode": "markers", "color": col, "legend": True})
        if phi > x0:
            d = (phi - x0) ** a_used
            tc.append({"name": f"φ = {phi:g}", "x": [p[0] * d for p in pts],
                       "y": [p[1] * d for p in pts], "mode": "markers", "color": col,
                       "legend": True})
    specs.append({"name": "tau_r", "title": "τr (G′ = G″) against age t*", "caption":
                  "Converged, jammed spectra only.", "x": {"title": "t*", "log": True},
                  "y": {"title": "τr (units of t*)", "log": True}, "traces": tr})
    specs.append({"name": "tau_r_collapse", "title": f"Collapse: τr Δφ^a against t* Δφ^a, a = "
                  f"{a_used:.3g}" + (" (fitted)" if a is not None else " (the paper's)")
                  + f", φc = {x0:.4f}", "caption": "Δφ = φ − φc.",
                  "x": {"title": "t* Δφ^a", "log": True}, "y": {"title": "τr Δφ^a", "log": True},
                  "traces": tc})
    return specs


# ----------------------------------------------------------------------------- jamming
_POINT_INTS = ("dim", "n", "seed", "fire_steps", "newton_steps")
_POINT_BOOLS = ("jammed", "converged", "gstar_unjammed", "gstar_shear_stable")


def read_points_csv(path) -> list[dict]:
    """The rows of a jamming ``points_<D>d.csv`` (``foamlab.analysis.jamming.points_csv``) as
    point dicts: integers, booleans (1/0) and floats; empty cells None."""
    import csv

    out = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            rec = {}
            for k, v in row.items():
                if v is None or v == "":
                    rec[k] = None
                elif k in _POINT_INTS:
                    rec[k] = int(float(v))
                elif k in _POINT_BOOLS:
                    rec[k] = v.strip() in ("1", "True", "true")
                else:
                    rec[k] = _finite(v)
            out.append(rec)
    return out


def load_jamming_data(folder) -> dict:
    """A jamming data folder (``summary.json`` with ``dims``, ``points_<D>d.csv``) as a study
    summary whose ``dims[D]["points"]`` are the CSV's rows."""
    folder = Path(folder)
    doc = json.loads((folder / "summary.json").read_text())
    dims = doc.get("dims") if isinstance(doc, dict) else None
    if not isinstance(dims, dict) or not dims:
        raise ValueError(f"{folder / 'summary.json'}: no 'dims' (not a jamming summary)")
    for d, res in dims.items():
        csv_path = folder / f"points_{d}d.csv"
        if csv_path.is_file():
            res["points"] = read_points_csv(csv_path)
    return doc


def _trusted_g0(p: dict) -> bool:
    """The G0 records the ⟨G0⟩ fit uses: a converged, shear-stable, jammed minimum."""
    return (p.get("g0") is not None and p.get("converged") is not False
            and p.get("gstar_shear_stable") is not False and not p.get("gstar_unjammed"))


def _bin_means(x, y, per_decade: float = 4):
    """Mean y and geometric-mean x in bins of 1/per_decade decades of x (the ⟨G0⟩ rule)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not x.size:
        return [], []
    k = np.floor(np.log10(x) * per_decade).astype(int)
    bx, by = [], []
    for b in np.unique(k):
        sel = k == b
        m = float(y[sel].mean())
        if m > 0:
            bx.append(float(np.exp(np.log(x[sel]).mean())))
            by.append(m)
    return bx, by


def _fmt_fit(fit: dict) -> str:
    v, e = fit.get("value"), fit.get("stderr")
    return f"{v:.3f}" + (f" ± {e:.3f}" if e is not None else "")


def _jamming_figure(name, title, caption, dims: dict, quantity: str, ylabel: str) -> dict:
    """One figure: ``quantity`` (``z_excess``, ``pressure`` or ``g0``) against Δφ of every
    jammed point with Δφ > 0, both dimensions, the fitted line over its window (dashed) and the
    literature slope through the fit's middle (dotted)."""
    traces = []
    lit_shown = False
    for d in sorted(dims, key=lambda k: int(k)):
        res = dims[d] or {}
        dim = int(res.get("dim", d))
        col = DIM_COLORS.get(dim, "#000")
        zc = float(res.get("z_c", 2 * dim))
        pts = [p for p in res.get("points") or [] if p.get("jammed")
               and p.get("converged") is not False and (p.get("dphi") or 0) > 0]
        if quantity == "g0":
            pts = [p for p in pts if _trusted_g0(p)]
        def value(p, zc=zc):
            if quantity == "z_excess":
                return None if p.get("z") is None else p["z"] - zc
            return p.get(quantity)

        xy = [(p["dphi"], value(p), p.get("seed")) for p in pts]
        xy = [(x, y, s) for x, y, s in xy if y is not None and y > 0]
        nvals = sorted(set(res.get("n") or []))
        lab = f"{dim}D" + (f", N = {', '.join(str(v) for v in nvals)}" if nvals else "")
        traces.append({"name": f"{lab}: points" if quantity == "g0" else lab,
                       "x": [a for a, _, _ in xy], "y": [b for _, b, _ in xy],
                       "mode": "markers", "color": col, "symbol": "circle-open"
                       if quantity == "g0" else "circle", "group": f"{dim}D",
                       "legend": True, "hover": [f"seed {s}" for _, _, s in xy]})
        fit = ((res.get("exponents") or {}).get(quantity) or {})
        if quantity == "g0" and xy:
            bx, by = _bin_means([a for a, _, _ in xy], [b for _, b, _ in xy])
            traces.append({"name": f"{dim}D: mean G0 per quarter decade", "x": bx, "y": by,
                           "mode": "markers", "symbol": "diamond", "size": 10, "color": col,
                           "group": f"{dim}D", "legend": True})
        if fit.get("value") is not None and fit.get("prefactor") and fit.get("window"):
            w = fit["window"]
            t = np.geomspace(w[0], w[1], 20)
            traces.append({"name": f"{dim}D fit: slope {_fmt_fit(fit)}", "x": t.tolist(),
                           "y": (fit["prefactor"] * t ** fit["value"]).tolist(),
                           "mode": "lines", "dash": "dash", "color": col, "group": f"{dim}D",
                           "legend": True, "hover": f"window {w[0]:.3g}-{w[1]:.3g}"})
            lit = (res.get("literature") or {}).get(quantity)
            if lit is not None:
                tm = math.sqrt(w[0] * w[1])
                ym = fit["prefactor"] * tm ** fit["value"]
                traces.append({"name": f"literature slope {lit:g}", "x": t.tolist(),
                               "y": (ym * (t / tm) ** lit).tolist(), "mode": "lines",
                               "dash": "dot", "color": "#555", "group": "literature",
                               "legend": not lit_shown})
                lit_shown = True
    return {"name": name, "title": title, "caption": caption,
            "x": {"title": "Δφ = φ − φ_J (φ_J of each seed, from p)", "log": True},
            "y": {"title": ylabel, "log": True, "exponentformat": "power", "dtick": "D2"},
            "traces": traces}


def jamming_specs(jamming: dict | None, folder=None) -> list[dict]:
    """The jamming study's figures (``summary["jamming"]`` of ``foamlab reproduce``, or
    :func:`load_jamming_data`): z − z_c, p and ⟨G0⟩ against Δφ in 2D and 3D, log–log, with
    the fitted lines. A dimension without ``points`` takes them from ``folder``'s
    ``points_<D>d.csv`` (the study's output folder) where there is one. None (or a
    skipped/failed study, or one without points) gives []."""
    dims = (jamming or {}).get("dims") if isinstance(jamming, dict) else None
    if not isinstance(dims, dict):
        return []
    dims = {d: dict(r) for d, r in dims.items() if isinstance(r, dict)}
    for d, r in dims.items():
        csv_path = None if folder is None else Path(folder) / f"points_{d}d.csv"
        if not r.get("points") and csv_path is not None and csv_path.is_file():
            r["points"] = read_points_csv(csv_path)
    dims = {d: r for d, r in dims.items() if r.get("points")}
    if not dims:
        return []
    return [
        _jamming_figure("jamming_z", "Jamming: z − z_c against Δφ (dashed: fit; dotted: "
                        "slope ½)", "Contact number of the non-rattlers at the relaxed "
                        "minimum, z_c = 2D; each point one seed at one φ.", dims, "z_excess",
                        "z − z_c"),
        _jamming_figure("jamming_p", "Jamming: pressure p against Δφ (dashed: fit; dotted: "
                        "slope 1)", "Virial pressure at the relaxed minimum (F0/length^(D−1),"
                        " box units).", dims, "pressure", "p (F0/length^(D−1))"),
        _jamming_figure("jamming_g0", "Jamming: static shear modulus G0 against Δφ (dashed: "
                        "fit of the mean G0; dotted: slope ½)", "Open circles: each trusted G0 "
                        "record; diamonds: the mean in quarter decades of Δφ, which the fit "
                        "uses.", dims, "g0", "G0 (F0/length^(D−1))"),
    ]


def to_figure(spec: dict):
    import plotly.graph_objects as go

    fig = go.Figure()
    for tr in spec["traces"]:
        kw = {"x": tr["x"], "y": tr["y"], "mode": tr.get("mode", "lines"), "name": tr["name"],
              "legendgroup": tr.get("group"), "showlegend": tr.get("legend", True)}
        if "lines" in kw["mode"]:
            kw["line"] = {"dash": tr.get("dash") or "solid", "color": tr.get("color")}
        if "markers" in kw["mode"]:
            kw["marker"] = {"symbol": tr.get("symbol", "circle"), "color": tr.get("color")}
            if tr.get("size"):
                kw["marker"]["size"] = tr["size"]
        if tr.get("hover"):
            kw["hovertext"] = tr["hover"]
        fig.add_trace(go.Scatter(**kw))
    fig.update_layout(title=spec["title"], template="plotly_white", width=760, height=480,
                      margin={"l": 60, "r": 20, "t": 60, "b": 50})
    for axis, update in (("x", fig.update_xaxes), ("y", fig.update_yaxes)):
        ax = spec[axis]
        update(title=ax["title"], type="log" if ax.get("log") else "linear",
               exponentformat=ax.get("exponentformat", "B"),
               **({"dtick": ax["dtick"]} if ax.get("dtick") else {}))
    return fig


def chromium() -> str | None:
    path = os.environ.get("FOAMLAB_CHROMIUM", "/usr/bin/chromium")
    return shutil.which(path) or (path if Path(path).is_file() else None) \
        or shutil.which("chromium")


def _png(pages: list[tuple[Path, Path]]) -> str | None:
    """Screenshot each HTML page into its PNG; returns None or why PNG was skipped."""
    exe = chromium()
    if exe is None:
        return ("PNG skipped: no Chromium found (install Debian's chromium, or set "
                "FOAMLAB_CHROMIUM); the HTML figures are complete")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return "PNG skipped: playwright is not installed (pip install playwright)"
    # Playwright's sync API refuses to run in a thread with a running asyncio loop (a
    # notebook, a server, a test session): render in a thread of our own, which has none.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(_screenshots, sync_playwright, exe, pages).result()


def _screenshots(sync_playwright, exe: str, pages: list[tuple[Path, Path]]) -> str | None:
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=exe, args=[
                "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
            page = browser.new_page(viewport={"width": 800, "height": 520})
            for html, png in pages:
                page.goto(html.resolve().as_uri())
                page.wait_for_selector(".plotly .main-svg", timeout=30_000)
                page.locator(".plotly-graph-div").first.screenshot(path=str(png))
            browser.close()
    except Exception as exc:  # noqa: BLE001 - PNG is optional; say why it failed
        return f"PNG skipped: Chromium failed ({type(exc).__name__}: {exc})"
    return None


def render(specs: list[dict], out: Path, *, png: bool = True, png_prefix: str = "") -> dict:
    """Write ``out/<name>.html`` per spec (plotly.js once, ``out/plotly.min.js``), the
    specs as ``out/data/<name>.json``, and PNGs (``out/<png_prefix><name>.png``). Returns
    ``{"html": [...], "png": [...], "data": [...], "png_note": str | None}`` (paths relative
    to ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "data").mkdir(exist_ok=True)
    html, data, pages = [], [], []
    for spec in specs:
        (out / "data" / f"{spec['name']}.json").write_text(json.dumps(spec, separators=(",", ":")))
        data.append(f"data/{spec['name']}.json")
        path = out / f"{spec['name']}.html"
        to_figure(spec).write_html(path, include_plotlyjs="directory", full_html=True)
        html.append(path.name)
        pages.append((path, out / f"{png_prefix}{spec['name'].replace('_', '-')}.png"))
    note = _png(pages) if png and pages else ("PNG not asked for" if pages else None)
    pngs = [p.name for _, p in pages if p.is_file()] if note is None else []
    index = "".join(f'<li><a href="{h}">{h}</a></li>' for h in html)
    (out / "index.html").write_text(f"<!doctype html><meta charset=utf-8><title>foamlab "
                                    f"reproduce: figures</title><ul>{index}</ul>")
    return {"html": html, "png": pngs, "data": data, "png_note": note}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foamlab.studies.reproduce.redraw",
                                 description="Redraw the figures from their data files.")
    ap.add_argument("data", help="folder of figure data files (<name>.json)")
    ap.add_argument("--out", required=True, help="where to write the HTML and PNG files")
    ap.add_argument("--png-prefix", default="", help="prefix of the PNG file names")
    ap.add_argument("--no-png", action="store_true")
    ap.add_argument("--jamming", action="store_true",
                    help="DATA is a jamming data folder (summary.json, points_<D>d.csv): draw "
                         "the jamming figures")
    args = ap.parse_args(argv)
    if args.jamming:
        try:
            specs = jamming_specs(load_jamming_data(args.data))
        except (OSError, ValueError) as exc:
            print(f"error: {args.data}: not a jamming data folder ({exc})", file=sys.stderr)
            return 2
        if not specs:
            print(f"error: no jamming points in {args.data}", file=sys.stderr)
            return 2
        res = render(specs, Path(args.out), png=not args.no_png, png_prefix=args.png_prefix)
        print(json.dumps(res, indent=1))
        return 0
    specs = []
    for f in sorted(Path(args.data).glob("*.json")):
        try:
            doc = json.loads(f.read_text())
        except ValueError:
            continue
        if isinstance(doc, dict) and "traces" in doc and "name" in doc:
            specs.append(doc)  # other JSON files (claims.json) are not figures
    if not specs:
        print(f"error: no figure data (<name>.json with traces) in {args.data}",
              file=sys.stderr)
        return 2
    res = render(specs, Path(args.out), png=not args.no_png, png_prefix=args.png_prefix)
    print(json.dumps(res, indent=1))
    return 0


