"""The analysis of one run: :func:`analyse_run` (docs/analysis.md lists every field).

Definitions follow Khakalo et al., Phys. Rev. E 98, 012607 (2018): ⟨R⟩/R_in ∝ t*^α in the
scaling state, ⟨A⟩ ∝ t*^α and N ∝ t*^(−Dα) from volume conservation, the coarsening time τc
(⟨R⟩/R_in = 2, or N = N0/2), the jamming coordination z_c = 2D (isostatic counting for
frictionless discs and spheres), the self-similar radius PDF, and the G'/G'' crossover time
τr against the age.
"""

from __future__ import annotations

import math

import numpy as np

from . import fits
from .fits import _f, nofit
from .rundata import RunData, as_run


def _count(v) -> int | None:
    """A bubble count read from a series (floats there) as the integer it is."""
    v = float(v)
    return int(v) if math.isfinite(v) and v == int(v) else None


SCHEMA = 1
KS_MAX_AGES = 6          # ages of the PDF compared pairwise
SMALL_FRACTION = 0.1     # bubbles below 0.1 R_max
KS_C05 = 1.358           # two-sample KS: D_crit = 1.358 sqrt((n + m)/(n m)) at the 5 % level
KS_LEVEL = 0.05          # the family-wise level of a run's self-similarity verdict
SELF_SIMILAR_RULE = ("no pair's two-sample KS p-value below 0.05 / (number of pairs): the "
                     "pairs of the run tested together at 5 % (Bonferroni)")


def ks_crit(level: float) -> float:
    """c(level) of the asymptotic two-sample KS critical value c √((n + m)/(n m)):
    √(−ln(level/2)/2) (1.358 at 5 %)."""
    return math.sqrt(-math.log(level / 2) / 2)


def _sizes(snaps: list[dict], ages: list[float]) -> tuple[int, int]:
    by = {float(s["t_star"]): s["radii"].size for s in snaps}
    return by[ages[0]], by[ages[1]]


def coarsening_rows(series: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The rows of the coarsening: from the last row at t* = 0 (the state coarsening starts
    from, N0) on; every column."""
    ts = series.get("t_star")
    if ts is None or ts.size == 0:
        return {}
    zero = np.flatnonzero(ts <= 0)
    start = int(zero[-1]) if zero.size else 0
    return {c: v[start:] for c, v in series.items()}


def _opts(opts: dict) -> dict:
    known = {"n_floor": fits.N_FLOOR, "band": fits.BAND, "slope_min": fits.SLOPE_MIN,
             "min_span_dec": fits.MIN_SPAN_DEC, "half_width_dec": fits.HALF_WIDTH_DEC,
             "shift_dec": fits.SHIFT_DEC, "window": None}
    bad = sorted(set(opts) - set(known))
    if bad:
        raise ValueError(f"unknown analysis option(s) {bad}; known: {sorted(known)}")
    return {**known, **opts}


def _alpha(rows: dict, dim: int, o: dict) -> tuple[dict, dict, dict]:
    """α and its window, the consistency exponents, the local slope curve."""
    t = rows.get("t_star", np.empty(0))
    r = rows.get("mean_R_over_R_in", np.empty(0))
    n = rows.get("N", np.empty(0))
    pos = np.flatnonzero(t > 0)
    empty = {"t_star": [], "slope": []}
    if pos.size < 5:
        why = "fewer than 5 coarsening rows with t* > 0"
        return nofit(why, rule=RULE), {"reason": why}, empty
    t_lo = float(t[pos[0]])
    below = np.flatnonzero((n < o["n_floor"]) & (t > 0))
    t_hi = float(t[below[0] - 1]) if below.size else float(t[pos[-1]])
    if not t_hi > t_lo:
        why = (f"N is below n_floor = {o['n_floor']} from t* = {t_lo:.3g} on: no rows left "
               "for a fit (a smaller foam needs a smaller n_floor)")
        return nofit(why, rule=RULE, n_floor=o["n_floor"]), {"reason": why}, empty
    base = {"rule": RULE, "n_floor": o["n_floor"], "band": o["band"],
            "slope_min": o["slope_min"], "min_span_dec": o["min_span_dec"],
            "half_width_dec": o["half_width_dec"], "range": [t_lo, t_hi]}
    g, s = fits.local_slopes(t[pos], r[pos], t_lo, t_hi, half_width_dec=o["half_width_dec"])
    curve = {"t_star": g.tolist(), "slope": [_f(v) for v in s]}
    if o["window"] is not None:
        window = (float(o["window"][0]), float(o["window"][1]))
        base["rule"] = "given window"
    else:
        window = fits.scaling_window(g, s, band=o["band"], slope_min=o["slope_min"],
                                     min_span_dec=o["min_span_dec"])
    if window is None:
        why = (f"no span of ≥ {o['min_span_dec']} decades in t* ∈ [{t_lo:.3g}, {t_hi:.3g}] "
               f"where the local slope stays ≥ {o['slope_min']} and within ±{o['band']}: "
               "the run has not reached a scaling state (or ends too early)")
        return nofit(why, **base), {"reason": why}, curve
    bounds = (t_lo, t_hi)
    a = fits.windowed_exponent(t[pos], r[pos], window, bounds, shift_dec=o["shift_dec"])
    if a is None:
        why = f"fewer than 3 rows in the window {window}"
        return nofit(why, **base), {"reason": why}, curve
    alpha = {**a, **base, "reason": None}
    cons: dict = {"window": a["window"], "reason": None}
    ma = rows.get("mean_A")
    fa = fits.windowed_exponent(t[pos], ma[pos], window, bounds,
                                shift_dec=o["shift_dec"]) if ma is not None else None
    cons["alpha_A"] = fa or nofit("no positive mean_A in the window")
    fn = fits.windowed_exponent(t[pos], n[pos], window, bounds, shift_dec=o["shift_dec"],
                                sign=-1.0 / dim)
    cons["alpha_N"] = fn or nofit("no N in the window")
    if fn is not None:
        cons["alpha_N"]["slope_N"] = -dim * fn["value"]
    cons["dim"] = dim
    for key, q in (("ratio_A", cons["alpha_A"]), ("ratio_N", cons["alpha_N"])):
        cons[key] = _ratio(q, alpha)
    return alpha, cons, curve


RULE = ("longest span of log-spaced centres (20 per decade) where the local slope "
        "d ln<R>/d ln t* (least squares over ±0.15 decade) stays >= slope_min and within "
        "±band of its mean, after t* > 0 and before N < n_floor; α = least-squares slope of "
        "ln<R>/R_in on ln t* over the series rows in it")


def _ratio(q: dict, ref: dict) -> dict:
    if q.get("value") is None or ref.get("value") in (None, 0):
        return nofit("an exponent is missing")
    v = q["value"] / ref["value"]
    e = math.hypot((q.get("stderr") or 0) / ref["value"],
                   v * (ref.get("stderr") or 0) / ref["value"])
    return {"value": v, "stderr": e, "deviation_sigma": abs(v - 1) / e if e > 0 else None,
            "reason": None}


def _tau_c(rows: dict) -> dict:
    t = rows.get("t_star", np.empty(0))
    out = {}
    r = rows.get("mean_R_over_R_in")
    v = fits.crossing_time(t, r, 2.0, rising=True) if r is not None else None
    out["R2"] = ({"value": v, "stderr": None, "criterion": "<R>/R_in = 2", "reason": None}
                 if v is not None else
                 nofit(f"<R>/R_in never reaches 2 (largest {np.nanmax(r):.3g})"
                       if r is not None and r.size else "no rows",
                       criterion="<R>/R_in = 2"))
    n = rows.get("N")
    if n is not None and n.size:
        n0 = float(n[0])
        v = fits.crossing_time(t, n, n0 / 2, rising=False)
        out["N_half"] = ({"value": v, "stderr": None, "criterion": "N = N0/2", "N0": n0,
                          "reason": None} if v is not None else
                         nofit(f"N never falls to N0/2 = {n0 / 2:g} (smallest "
                               f"{np.nanmin(n):g})", criterion="N = N0/2", N0=n0))
    else:
        out["N_half"] = nofit("no rows", criterion="N = N0/2")
    out["interpolation"] = "ln t* linear in ln y between the rows around the crossing"
    return out


def _z(rows: dict, dim: int) -> dict:
    t = rows.get("t_star", np.empty(0))
    z = rows.get("z", np.empty(0))
    zc = 2.0 * dim
    base = {"z_c": zc, "z_c_rule": "isostatic z_c = 2D (Maxwell counting, frictionless)"}
    ok = np.isfinite(z)
    if not ok.any():
        return {**base, "reason": "no z column"}
    t, z = t[ok], z[ok]
    below = z < zc
    first = int(np.argmax(below)) if below.any() else None
    returns = bool(first is not None and (z[first:] >= zc).any())
    last = int(np.flatnonzero(below)[-1]) if below.any() else None
    n_cross = int(np.count_nonzero(np.diff(below.astype(np.int8)) != 0))
    return {**base, "z_start": _f(z[0]), "z_end": _f(z[-1]), "z_min": _f(z.min()),
            "t_star_z_min": _f(t[int(np.argmin(z))]),
            "first_below": _f(t[first]) if first is not None else None,
            "returns_above": returns, "last_below": _f(t[last]) if last is not None else None,
            "crossings": n_cross, "fraction_below": float(below.mean()),
            "ends_below": bool(below[-1]), "reason": None}


def _radius_pdf(run: RunData, window: list | None) -> dict:
    snaps = [s for s in run.snapshots if s["radii"].size > 1 and (s["t_star"] or 0) > 0]
    out: dict = {"statistic": "two-sample Kolmogorov-Smirnov distance between the R/<R> "
                              "samples of snapshot pairs in the scaling window",
                 "small_rule": f"fraction of bubbles with R < {SMALL_FRACTION} R_max"}
    ages = []
    for s in snaps:
        u = s["radii"] / s["radii"].mean()
        ages.append({"t_star": float(s["t_star"]), "n": int(u.size),
                     "small_fraction": float(np.mean(s["radii"] < SMALL_FRACTION
                                                     * s["radii"].max())),
                     "cv": float(np.std(u))})
    out["ages"] = ages
    curves = []
    for e in run.radius_pdf or []:
        curves.append({"t_star": e.get("t_star"), "edges": e.get("edges"),
                       "density": e.get("density")})
    out["curves"] = curves
    if window is None:
        out["ks"] = nofit("no scaling window (α was not fitted)")
        out["in_window"] = []
        return out
    t0, t1 = window
    inw = [s for s in snaps if t0 <= s["t_star"] <= t1]
    if len(inw) > KS_MAX_AGES:
        idx = np.unique(np.linspace(0, len(inw) - 1, KS_MAX_AGES).round().astype(int))
        inw = [inw[i] for i in idx]
    out["in_window"] = [float(s["t_star"]) for s in inw]
    if len(inw) < 2:
        out["ks"] = nofit(f"{len(inw)} snapshot(s) in the scaling window; the statistic "
                          "needs 2", n_ages=len(inw))
        return out
    from scipy.stats import ks_2samp

    pairs = []
    for i in range(len(inw)):
        for j in range(i + 1, len(inw)):
            a = inw[i]["radii"] / inw[i]["radii"].mean()
            b = inw[j]["radii"] / inw[j]["radii"].mean()
            r = ks_2samp(a, b)
            crit = KS_C05 * math.sqrt((a.size + b.size) / (a.size * b.size))
            pairs.append({"t_star": [float(inw[i]["t_star"]), float(inw[j]["t_star"])],
                          "D": float(r.statistic), "p": float(r.pvalue), "D_crit": crit})
    ds = np.array([p["D"] for p in pairs])
    # one test per pair: the run's verdict holds the family of its pairs at 5 % (Bonferroni)
    p_family = KS_LEVEL / len(pairs)
    for pr in pairs:
        n_a, n_b = _sizes(inw, pr["t_star"])
        pr["D_crit_family"] = ks_crit(p_family) * math.sqrt((n_a + n_b) / (n_a * n_b))
    out["ks"] = {"value": float(ds.max()), "stderr": None, "median": float(np.median(ds)),
                 "min_p": float(min(p["p"] for p in pairs)), "n_ages": len(inw),
                 "p_family": p_family,
                 "self_similar": bool(all(p["p"] >= p_family for p in pairs)),
                 "self_similar_rule": SELF_SIMILAR_RULE,
                 "pairs_above_5pct": int(sum(p["D"] >= p["D_crit"] for p in pairs)),
                 "pairs": pairs, "reason": None}
    sm = [a["small_fraction"] for a in ages if t0 <= a["t_star"] <= t1]
    out["small_fraction_window"] = {"value": float(np.mean(sm)),
                                    "stderr": float(np.std(sm, ddof=1) / math.sqrt(len(sm)))
                                    if len(sm) > 1 else None, "n_ages": len(sm)}
    return out


def trusted_tau_r(records: list[dict], epsilon: float | None) -> tuple[list[dict], dict]:
    """The records whose τr is usable, as ``{"t_star", "tau_r", "tau_r_t_star"}``, and the
    counts of the excluded ones by reason (a record is counted once, in this order:
    not converged, unjammed, shear unstable, no crossing)."""
    counts = {"total": len(records), "not_converged": 0, "unjammed": 0,
              "shear_unstable": 0, "no_crossing": 0}
    used = []
    for rec in records:
        if rec.get("converged") is False:
            counts["not_converged"] += 1
        elif rec.get("unjammed"):
            counts["unjammed"] += 1
        elif rec.get("shear_stable") is False:
            counts["shear_unstable"] += 1
        elif _f(rec.get("tau_r")) is None or _f(rec.get("t_star")) is None:
            counts["no_crossing"] += 1
        else:
            tr = float(rec["tau_r"])
            used.append({"t_star": float(rec["t_star"]), "tau_r": tr,
                         "tau_r_t_star": tr * epsilon if epsilon else None,
                         "g0": _f(rec.get("g0")), "g_aff": _f(rec.get("g_aff"))})
    counts["used"] = len(used)
    return used, counts


def _tau_r(run: RunData) -> dict:
    used, counts = trusted_tau_r(run.gstar, run.epsilon)
    out = {"records": used, "excluded": counts,
           "units": "tau_r: mechanical time; tau_r_t_star = epsilon * tau_r (units of t*)"}
    pts = [(u["t_star"], u["tau_r"]) for u in used if u["t_star"] > 0]
    fit = fits.power_fit(*zip(*pts, strict=True)) if len(pts) >= 3 else None
    out["age_exponent"] = ({"value": fit["slope"], "stderr": fit["stderr"],
                            "n_points": fit["n_points"], "model": "tau_r ∝ t*^s",
                            "reason": None} if fit is not None else
                           nofit(f"{len(pts)} trusted τr at t* > 0; the fit needs 3",
                                 model="tau_r ∝ t*^s"))
    return out


def analyse_run(run_or_path, **opts) -> dict:
    """The analysis of one run (a :class:`RunData` or a run folder's path): a JSON-able dict
    with ``alpha``, ``consistency``, ``tau_c``, ``z``, ``radius_pdf``, ``tau_r`` and the
    run's identity; docs/analysis.md describes every field. Options (keyword): ``n_floor``,
    ``band``, ``slope_min``, ``min_span_dec``, ``half_width_dec``, ``shift_dec`` (the window
    rule), ``window=(t0, t1)`` (a window given by hand instead of the rule)."""
    o = _opts(opts)
    run = as_run(run_or_path)
    dim = run.dim
    rows = coarsening_rows(run.series)
    alpha, cons, curve = _alpha(rows, dim, o)
    summ = run.summary or {}
    t = rows.get("t_star", np.empty(0))
    n = rows.get("N", np.empty(0))
    return {
        "schema": SCHEMA, "kind": "run",
        "path": str(run.path) if run.path else None, "name": run.name,
        "dim": dim, "phi": _f(run.scene.get("phi")), "seed": run.scene.get("seed"),
        "epsilon": run.epsilon, "n_initial": _count(n[0]) if n.size else None,
        "n_final": _count(n[-1]) if n.size else None,
        "t_star_end": _f(t[-1]) if t.size else None,
        "stop_reason": summ.get("stop_reason"), "ok": summ.get("ok"),
        "rows": int(t.size),
        "alpha": alpha, "local_slope": curve, "consistency": cons,
        "tau_c": _tau_c(rows), "z": _z(rows, dim),
        "radius_pdf": _radius_pdf(run, alpha.get("window") if alpha.get("value") is not None
                                  else None),
        "tau_r": _tau_r(run),
    }
