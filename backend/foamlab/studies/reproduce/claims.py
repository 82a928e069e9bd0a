"""The claims table of ``foamlab reproduce``: each claim of the paper (Khakalo et al., Phys.
Rev. E 98, 012607, 2018) beside what the study measured (docs/reproduction.md, "Claims").

A claim is ``{"id", "claim", "paper", "ours", "agree", "criterion", "source", "note"}``:
``paper`` the paper's value (a number, or text where it states no number), ``ours`` the
measured value (``{"value", "stderr", ...}``, or a list of them per φ), ``agree`` true/false,
or null where the claim cannot be decided from this study (``note`` says why), and
``criterion`` the rule ``agree`` applies. A numeric claim agrees when
``|ours − paper| ≤ max(2 σ, tol)`` with σ our standard error (0 if unknown) and ``tol`` the
precision of the paper's own statement (stated per claim).
"""

from __future__ import annotations

import math

import numpy as np

ALPHA_PAPER = 0.45
ALPHA_DRY = 0.5
PHI_C_PAPER = 0.873
COLLAPSE_PAPER = 0.55


def _v(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _num(x) -> float | None:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


UNDECIDED = 4  # 2σ above UNDECIDED × tol: the measurement cannot decide (agree null)


def within(value, stderr, paper: float, tol: float) -> bool | None:
    """``|value − paper| ≤ max(2σ, tol)``; None when there is no value or when 2σ exceeds
    :data:`UNDECIDED` × tol (an error bar that wide agrees with anything)."""
    v = _num(value)
    if v is None:
        return None
    s = _num(stderr) or 0.0
    if 2 * s > UNDECIDED * tol:
        return None
    return bool(abs(v - paper) <= max(2 * s, tol))


def _rule(tol: float) -> str:
    return (f"|ours − paper| ≤ max(2σ, {tol:g}); undecided (null) when 2σ > "
            f"{UNDECIDED * tol:g}")


def claim(cid, text, paper, ours, agree, criterion, source, note=None) -> dict:
    return {"id": cid, "claim": text, "paper": paper, "ours": ours, "agree": agree,
            "criterion": criterion, "source": source, "note": note}


def _groups(an: dict | None) -> dict[float, dict]:
    return {float(g["key"]): g for g in (an or {}).get("groups", [])
            if isinstance(g.get("key"), int | float)}


def _per_phi(groups: dict[float, dict], pick, phis) -> list[dict]:
    out = []
    for phi in phis:
        q = pick(groups[phi])
        out.append({"phi": phi, "value": _v(q, "value"), "stderr": _v(q, "stderr"),
                    "n": _v(q, "n")})
    return out


def _all(flags: list, per: list[dict] | None = None) -> bool | None:
    """A claim over several φ: false if any φ disagrees, true if every φ agrees, else null
    (some φ undecided). Each entry of ``per`` gets its own ``agree``."""
    for d, f in zip(per or [], flags, strict=False):
        d["agree"] = f
    if any(f is False for f in flags):
        return False
    if flags and all(f is True for f in flags):
        return True
    return None


def _ratio(g: dict, key: str) -> dict:
    a, b = _v(g, key, "value"), _v(g, "alpha", "value")
    if a is None or not b:
        return {"value": None, "stderr": None}
    sa, sb = _v(g, key, "stderr") or 0.0, _v(g, "alpha", "stderr") or 0.0
    r = a / b
    return {"value": r, "stderr": math.hypot(sa / b, r * sb / b), "n": _v(g, "alpha", "n")}


def _log_slope(xs, ys) -> dict | None:
    x, y = np.asarray(xs, float), np.asarray(ys, float)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    x, y = np.log(x[ok]), np.log(y[ok])
    if x.size < 3:
        return None
    A = np.vstack([x, np.ones_like(x)]).T
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = x.size - 2
    s2 = float(res[0]) / dof if res.size and dof > 0 else 0.0
    se = math.sqrt(s2 / float(np.sum((x - x.mean()) ** 2)))
    return {"value": float(coef[0]), "stderr": se, "n_points": int(x.size)}


def _trusted(rec: dict) -> bool:
    return bool(rec.get("converged") is not False and not rec.get("unjammed")
                and rec.get("shear_stable") is not False and rec.get("g_prime"))


SCALING_RULE = ("a run counts when its α window reaches the coarsening time: window end ≥ τc "
                "(τc by ⟨R⟩/R_in = 2), since the scaling form ⟨R⟩ ∝ (t*/τc)^α is for t* ≫ τc; "
                "mean ± standard error over those runs")


def in_scaling_state(run: dict) -> bool:
    """A run's analysis whose α window reaches its τc (:data:`SCALING_RULE`)."""
    w, tc = _v(run, "alpha", "window"), _num(_v(run, "tau_c", "R2", "value"))
    return bool(w) and _v(run, "alpha", "value") is not None and tc is not None and w[1] >= tc


def scaling_alpha(an: dict | None) -> dict[float, dict]:
    """Per φ, α over the runs of ``an`` (an :func:`foamlab.analysis.analyse_runs` output)
    whose α window reaches τc (:data:`SCALING_RULE`), seeds combined; ``n_runs`` the runs with
    an α window, ``n_before_tau_c`` those whose window ends before τc (or that never reach
    ⟨R⟩/R_in = 2) and are left out, ``alpha_all`` α over every run with a window."""
    from foamlab.analysis.runs import seed_mean

    by: dict[float, list[dict]] = {}
    for r in (an or {}).get("runs", []):
        phi = _num(r.get("phi"))
        if phi is not None:
            by.setdefault(phi, []).append(r)
    out = {}
    for phi, rs in sorted(by.items()):
        with_w = [r for r in rs if _v(r, "alpha", "value") is not None
                  and _v(r, "alpha", "window")]
        ok = [r for r in with_w if in_scaling_state(r)]
        m = seed_mean([_v(r, "alpha", "value") for r in ok],
                      [_v(r, "alpha", "stderr") for r in ok])
        every = seed_mean([_v(r, "alpha", "value") for r in with_w],
                          [_v(r, "alpha", "stderr") for r in with_w])
        out[phi] = {"phi": phi, "value": m["value"], "stderr": m["stderr"], "n": m["n"],
                    "n_runs": len(rs), "n_with_window": len(with_w),
                    "n_before_tau_c": len(with_w) - len(ok),
                    "alpha_all": {"value": every["value"], "stderr": every["stderr"],
                                  "n": every["n"]},
                    "ratios": {key: _run_ratios(ok, key) for key in ("alpha_N", "alpha_A")}}
    return out


def _run_ratios(runs: list[dict], key: str) -> dict:
    """Per run, the consistency exponent ``key`` over α's window divided by α; seeds combined
    (one run: its error propagated from the two fits')."""
    from foamlab.analysis.runs import seed_mean

    vals, errs = [], []
    for r in runs:
        a, sa = _v(r, "alpha", "value"), _v(r, "alpha", "stderr") or 0.0
        b, sb = _v(r, "consistency", key, "value"), _v(r, "consistency", key, "stderr") or 0.0
        if a and b is not None:
            q = b / a
            vals.append(q)
            errs.append(math.hypot(sb / a, q * sa / a))
    m = seed_mean(vals, errs)
    return {"value": m["value"], "stderr": m["stderr"], "n": m["n"]}


def _not_scaling_note(per: list[dict]) -> str | None:
    left = [f"φ = {d['phi']:g}: {d['n_before_tau_c']} of {d['n_with_window']}"
            for d in per if d.get("n_before_tau_c")]
    return ("runs whose α window ends before τc (not in the scaling state yet), left out: "
            + ", ".join(left)) if left else None


Z_SMOOTH_DT = 10.0  # t*: the running mean of z that z_dip_checks reads, like a plotted curve


def smoothed_z_crossings(run: dict, z_c: float = 4.0) -> dict:
    """z of one run read as a curve: the mean of z over the preceding :data:`Z_SMOOTH_DT`
    (rows from t* ≥ Z_SMOOTH_DT on); ``first_below`` the first t* where it is below z_c,
    ``returns_above`` whether it is above z_c again at a later t*, ``fraction_below`` the
    fraction of those rows below z_c (all null without a z series)."""
    t = np.asarray(run["series"].get("t_star", []), dtype=float)
    z = np.asarray(run["series"].get("z", []), dtype=float)
    out = {"first_below": None, "returns_above": None, "fraction_below": None}
    if t.size > 1 and z.size == t.size:
        c = np.concatenate([[0.0], np.cumsum(z)])
        lo = np.searchsorted(t, t - Z_SMOOTH_DT, side="left")
        mean = (c[1:] - c[lo]) / (np.arange(1, t.size + 1) - lo)
        use = t >= Z_SMOOTH_DT
        below = use & (mean < z_c)
        if use.any():
            out["fraction_below"] = float(below.sum() / use.sum())
        if below.any():
            k = int(np.argmax(below))
            out["first_below"] = float(t[k])
            out["returns_above"] = bool((use[k:] & (mean[k:] >= z_c)).any())
        else:
            out["returns_above"] = False
    return out


def z_dip_checks(runs: list[dict], z_c: float = 4.0) -> dict:
    """Two readings of "when z dips below z_c" besides the first row below it, per run
    (seeds combined as mean ± standard error): ``first_below_smoothed``, the first t* at
    which the mean of z over the preceding :data:`Z_SMOOTH_DT` (a curve read by eye, without
    the row-to-row fluctuations) is below z_c; and ``relaxed``, the G* probes' states
    relaxed to a force-balanced minimum at frozen radii (the quasistatic state, no lag of
    the mechanics behind the gas): ``first_unjammed_age`` the first probe age whose
    converged minimum is unjammed (G0 = 0), ``last_jammed_age`` the probe age before it,
    and per run the ages of converged jammed / unjammed minima."""
    from foamlab.analysis.runs import seed_mean

    smooth, first_un, last_j, per_run = [], [], [], []
    for r in runs:
        ts = smoothed_z_crossings(r, z_c)["first_below"]
        smooth.append(ts)
        recs = sorted((g for g in r.get("gstar") or [] if g.get("converged")),
                      key=lambda g: g.get("t_star_target") or g.get("t_star") or 0.0)
        ages = [(float(g.get("t_star_target") or g.get("t_star")), bool(g.get("unjammed")))
                for g in recs]
        fu = next((a for a, un in ages if un), None)
        lj = max((a for a, un in ages if not un and (fu is None or a < fu)), default=None)
        first_un.append(fu)
        last_j.append(lj if fu is not None else None)
        per_run.append({"seed": r.get("seed"), "first_below_smoothed": ts,
                        "jammed_ages": [a for a, un in ages if not un],
                        "unjammed_ages": [a for a, un in ages if un]})
    pick = ("value", "stderr", "n")
    return {"first_below_smoothed": {k: seed_mean(smooth)[k] for k in pick},
            "smoothing_dt_star": Z_SMOOTH_DT,
            "relaxed": {"first_unjammed_age": {k: seed_mean(first_un)[k] for k in pick},
                        "last_jammed_age": {k: seed_mean(last_j)[k] for k in pick},
                        "runs": per_run}}


def gstar_shape(runs: list[dict], phi: float) -> dict:
    """From the spectra of the runs at ``phi`` (trusted ones only): the end slopes of G′
    (plateaus: slope → 0), G′ at the ends against G0 and G_aff, the slope of G′ where
    G′ = √(G0 G_aff) (the crossover: ½ near φc), and how G0 and G″ change with age (the
    slopes of ln G0 and ln G″ at the middle frequency against ln t*)."""
    recs = [g for r in runs if abs(r["phi"] - phi) < 1e-9 for g in r["gstar"] if _trusted(g)]
    if not recs:
        return {"reason": f"no trusted G* spectrum at φ = {phi}", "n_spectra": 0}
    lo, hi, mid, ratio_lo, ratio_hi = [], [], [], [], []
    ages, g0s, gdd = [], [], []
    for g in recs:
        w = np.asarray(g["omega"], float)
        gp = np.asarray(g["g_prime"], float)
        gpp = np.asarray(g["g_double_prime"], float)
        lw, lg = np.log(w), np.log(np.maximum(gp, 1e-300))
        s = np.gradient(lg, lw)
        lo.append(float(s[:3].mean()))
        hi.append(float(s[-3:].mean()))
        g0, ga = _num(g.get("g0")), _num(g.get("g_aff"))
        if g0 and ga and g0 > 0:
            ratio_lo.append(float(gp[0] / g0))
            ratio_hi.append(float(gp[-1] / ga))
            target = math.log(math.sqrt(g0 * ga))
            k = int(np.argmin(np.abs(lg - target)))
            mid.append(float(s[k]))
            ages.append(float(g["t_star"]))
            g0s.append(g0)
            gdd.append(float(gpp[len(gpp) // 2]))

    def ms(v):
        return {"value": float(np.mean(v)) if v else None,
                "stderr": float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None,
                "n": len(v)}

    return {"phi": phi, "n_spectra": len(recs), "slope_low": ms(lo), "slope_high": ms(hi),
            "g_low_over_g0": ms(ratio_lo), "g_high_over_g_aff": ms(ratio_hi),
            "slope_crossover": ms(mid), "g0_age_slope": _log_slope(ages, g0s),
            "g2_age_slope": _log_slope(ages, gdd), "reason": None}


RATIO_BINS = (1.0, 3.0, 10.0, 30.0, 100.0, 1000.0, math.inf)


def crossover_by_ratio(runs: list[dict]) -> list[dict]:
    """The crossover slope d ln G′/d ln ω where G′ = √(G0 G_aff), over every trusted spectrum
    of ``runs`` (all φ and ages), binned by the plateau ratio G_aff/G0 (:data:`RATIO_BINS`):
    per bin ``ratio`` [lo, hi), ``n``, ``slope`` (mean ± standard error) and ``phis``. The
    ω^½ regime needs plateaus far apart; this shows how the slope moves as they separate."""
    rows = []
    for r in runs:
        for g in r.get("gstar") or []:
            g0, ga = _num(g.get("g0")), _num(g.get("g_aff"))
            if not _trusted(g) or not g0 or g0 <= 0 or not ga or ga <= g0:
                continue
            w = np.asarray(g["omega"], float)
            lg = np.log(np.maximum(np.asarray(g["g_prime"], float), 1e-300))
            s = np.gradient(lg, np.log(w))
            k = int(np.argmin(np.abs(lg - 0.5 * math.log(g0 * ga))))
            rows.append((ga / g0, float(s[k]), float(r["phi"])))
    out = []
    for lo, hi in zip(RATIO_BINS[:-1], RATIO_BINS[1:], strict=True):
        sel = [x for x in rows if lo <= x[0] < hi]
        if not sel:
            continue
        v = [x[1] for x in sel]
        out.append({"ratio": [lo, None if math.isinf(hi) else hi], "n": len(v),
                    "slope": {"value": float(np.mean(v)), "stderr":
                              float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1
                              else None},
                    "phis": sorted({x[2] for x in sel})})
    return out


def _collapse_entry(col: dict) -> dict:
    boot = col.get("bootstrap") or {}
    errs = [e for e in (col.get("stderr"), boot.get("stderr")) if e is not None]
    return {"value": col.get("value"), "stderr": max(errs) if errs else None,
            "stderr_fit": col.get("stderr"), "stderr_bootstrap": boot.get("stderr"),
            "ci95_bootstrap": boot.get("ci95"), "phi_c": col.get("phi_c"),
            "n_groups": col.get("n_groups"), "n_points": col.get("n_points"),
            "reason": col.get("reason")}


def collapse_readings(mech: dict | None, col: dict) -> dict:
    """The τr collapse claim's ``ours``: the analysis's collapse over every trusted τr (the
    verdict's), and, at the same φc and at the paper's 0.873, the collapse over the records
    after the induction period (each run's ages from the start of its α window)."""
    from foamlab.analysis.runs import tau_r_collapse

    ours = _collapse_entry(col)
    by: dict = {}
    for a in (mech or {}).get("runs", []):
        if _num(a.get("phi")) is not None:
            by.setdefault(float(a["phi"]), []).append(a)
    keyed = sorted(by.items())
    if not keyed:
        return ours
    pc = _num(col.get("phi_c"))
    if pc is not None:
        ours["after_induction"] = _collapse_entry(tau_r_collapse(keyed, pc,
                                                                 after_induction=True))
    ours["at_paper_phi_c"] = {
        "all_ages": _collapse_entry(tau_r_collapse(keyed, PHI_C_PAPER)),
        "after_induction": _collapse_entry(tau_r_collapse(keyed, PHI_C_PAPER,
                                                          after_induction=True))}
    return ours


def beta_at_phi_c(phi, tau, phi_c: float = PHI_C_PAPER) -> dict:
    """β of ``tau ∝ (phi − phi_c)^(−β)`` with φc held at ``phi_c`` (a straight line in log-log
    over the φ above it): ``{"value", "stderr", "phi_c", "phi", "local"}``, ``local`` the
    exponent between neighbouring φ (how far the points are from one power law)."""
    from foamlab.analysis.fits import power_fit

    pts = sorted((float(p), float(t)) for p, t in zip(phi, tau, strict=False)
                 if _num(p) is not None and _num(t) and p > phi_c + 1e-9 and t > 0)
    out = {"value": None, "stderr": None, "phi_c": phi_c, "phi": [p for p, _ in pts]}
    f = power_fit([p - phi_c for p, _ in pts], [t for _, t in pts]) if len(pts) >= 2 else None
    if f is None:
        return {**out, "reason": f"{len(pts)} φ above φc = {phi_c} with a finite τc"}
    local = [{"phi": [a[0], b[0]], "beta": -math.log(b[1] / a[1]) /
              math.log((b[0] - phi_c) / (a[0] - phi_c))}
             for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return {**out, "value": -f["slope"], "stderr": f["stderr"], "local": local}


def _nearest(phis, target):
    return min(phis, key=lambda p: abs(p - target)) if phis else None


def build_claims(analyses: dict, runs: list[dict], jamming: dict | None, mode: str) -> list[dict]:
    """The claims table from the sweeps' analyses (``analyses``: name -> analyse_runs
    output; ``main``, and in full mode ``fine``, ``all_phi``, ``mechanics``), the study's
    runs (:func:`.figures.collect_runs`) and the jamming summary."""
    main = _groups(analyses.get("main"))
    fine = _groups(analyses.get("fine"))
    mech = analyses.get("mechanics") or analyses.get("main")
    div_an = analyses.get("all_phi") or analyses.get("main")
    phis = sorted(main)
    out = []

    # induction period
    ind = []
    for phi in phis:
        rs = [r for r in runs if r["sweep"] == "main" and r["phi"] == phi]
        r1 = []
        for r in rs:
            t = np.asarray(r["series"].get("t_star", []))
            y = np.asarray(r["series"].get("mean_R_over_R_in", []))
            if t.size and t[-1] >= 1:
                r1.append(float(np.interp(1.0, t, y)))
        starts = [_v(a, "alpha", "window") for a in (analyses.get("main") or {}).get("runs", [])
                  if a.get("phi") == phi and _v(a, "alpha", "window")]
        ind.append({"phi": phi, "R_over_R_in_at_t1": float(np.mean(r1)) if r1 else None,
                    "window_start": float(np.mean([w[0] for w in starts])) if starts else None})
    flags = [(d["R_over_R_in_at_t1"] < 1.2 and (d["window_start"] is None
                                                 or d["window_start"] >= 1.0))
             if d["R_over_R_in_at_t1"] is not None else None for d in ind]
    out.append(claim("induction", "An induction period: ⟨R⟩ stays about constant (while the PDF "
                     "broadens) before the scaling state", "qualitative (Fig. 2a, 3a)", ind,
                     _all(flags, ind), "at every φ: ⟨R⟩/R_in < 1.2 at t* = 1 and the scaling "
                     "window (α fit) starts at t* ≥ 1", "main"))
    # α near jamming and well above: over the runs that reach the scaling state
    alpha_an = analyses.get("all_phi") or analyses.get("main")
    a_runs = scaling_alpha(alpha_an)
    a_phis = sorted(a_runs)
    a_src = "all_phi (main + fine)" if analyses.get("all_phi") else "main"
    near = [p for p in a_phis if 0.875 < p <= 0.905]
    if near:
        per = [a_runs[p] for p in near]
        flags = [within(d["value"], d["stderr"], ALPHA_PAPER, 0.05) for d in per]
        # a φ none of whose runs reached the scaling state is not a test of the claim
        flags = [None if d["n"] == 0 else f for d, f in zip(per, flags, strict=True)]
        out.append(claim("alpha_near_jamming", "⟨R⟩ ∝ t*^α with α ≈ 0.45 near jamming (the φ "
                         "that reach the scaling state)", ALPHA_PAPER, per, _all(flags, per),
                         _rule(0.05) + " at each φ in (0.875, 0.905]; " + SCALING_RULE,
                         a_src, note=_not_scaling_note(per)))
    far = [p for p in a_phis if p >= 0.94]
    if far:
        per = [a_runs[p] for p in far]
        trend = None
        a_near = [a_runs[p]["value"] for p in near if a_runs[p]["value"] is not None]
        if per[0]["value"] is not None and a_near:
            trend = per[0]["value"] > max(a_near)
        flags = [None if d["n"] == 0 else within(d["value"], d["stderr"], ALPHA_DRY, 0.05)
                 for d in per]
        notes = [x for x in (None if trend is None else f"α(φ = {far[0]}) > α near jamming: "
                             f"{str(trend).lower()}", _not_scaling_note(per)) if x]
        out.append(claim("alpha_trend", "α grows towards the dry value ½ well above jamming "
                         "(≈ 0.5 at φ = 0.95)", ALPHA_DRY, per, _all(flags, per), _rule(0.05) +
                         " at φ ≥ 0.94; " + SCALING_RULE, a_src,
                         note="; ".join(notes) or None))
    # consistency exponents
    for cid, key, text in (("N_scaling", "alpha_N", "N ∝ t*^(−Dα) (D = 2: −2α)"),
                           ("A_scaling", "alpha_A", "⟨A⟩ ∝ t*^α")):
        per = []
        for p in a_phis:
            every = _ratio(main[p], key) if p in main else {"value": None}
            d = {"phi": p, **a_runs[p]["ratios"][key], "n_before_tau_c":
                 a_runs[p]["n_before_tau_c"], "n_with_window": a_runs[p]["n_with_window"],
                 "all_runs": {k: every.get(k) for k in ("value", "stderr", "n")}}
            if d["n"] or every["value"] is not None:
                per.append(d)
        flags = [None if not d["n"] else within(d["value"], d["stderr"], 1.0, 0.1)
                 for d in per]
        out.append(claim(cid, text, 1.0, per, _all(flags, per) if per else None,
                         "the exponent over α's window divided by α, per run: " + _rule(0.1) +
                         " at each φ; " + SCALING_RULE + " (`all_runs`: every run of main "
                         "with a window, not used for the verdict)", a_src,
                         note=_not_scaling_note(per) if per else
                         "no φ reached a scaling window"))
    # φc and β from τc
    div = _v(div_an, "across", "tau_c_divergence") or {}
    r2 = div.get("R2") or {}
    crit_used = "⟨R⟩/R_in = 2"
    if _v(r2, "phi_c", "value") is None and _v(div, "N_half", "phi_c", "value") is not None:
        r2, crit_used = div["N_half"], "N = N0/2 (the ⟨R⟩/R_in = 2 fit failed: " + \
            str(r2.get("reason")) + ")"
    pc = dict(r2.get("phi_c") or {"value": None, "stderr": None})
    boot = _v(r2, "bootstrap", "phi_c_stderr")
    if pc.get("value") is not None and boot is not None:
        pc["stderr"] = max(pc.get("stderr") or 0.0, boot)
        pc["stderr_rule"] = "the larger of the fit's and the seed bootstrap's"
    out.append(claim("phi_c", "φc ≈ 0.873 from τc ∝ (φ − φc)^(−β)", PHI_C_PAPER, pc,
                     within(pc.get("value"), pc.get("stderr"), PHI_C_PAPER, 0.002),
                     _rule(0.002) + f" (τc by {crit_used})", "all_phi" if
                     "all_phi" in analyses else "main", note=r2.get("reason")))
    for crit, label in (("R2", "⟨R⟩/R_in = 2"), ("N_half", "N = N0/2")):
        f = div.get(crit) or {}
        b = dict(f.get("beta") or {"value": None, "stderr": None})
        bs = _v(f, "bootstrap", "beta_stderr")
        if b.get("value") is not None and bs is not None:
            b["stderr"] = max(b.get("stderr") or 0.0, bs)
        b["at_paper_phi_c"] = beta_at_phi_c(f.get("phi") or [], f.get("tau_c") or [])
        out.append(claim(f"beta_{crit}", f"τc ∝ Δφ^(−0.45), τc by {label}", ALPHA_PAPER, b,
                         within(b.get("value"), b.get("stderr"), ALPHA_PAPER, 0.1),
                         _rule(0.1) + " (the paper: \"reasonably fit\", deviations at small Δφ;"
                         " at_paper_phi_c, not used for the verdict: β of a fit with φc held at "
                         "the paper's 0.873)",
                         "all_phi" if "all_phi" in analyses else "main", note=f.get("reason")))
    # z against z_c
    g87 = main.get(_nearest([p for p in phis if p <= 0.872], 0.87) or -1)
    if g87:
        fb = _v(g87, "z", "first_below")
        extra = z_dip_checks([r for r in runs if r["sweep"] == "main"
                              and r["phi"] == g87["key"]])
        out.append(claim("z_0.87", "At φ = 0.87, z dips below z_c = 4 about half way through "
                         "the run (t* ≈ 50 of 100)", 50.0, {"phi": g87["key"], **(fb or {}),
                                                           "runs_below": _v(g87, "z", "runs_below"),
                                                           "n_runs": g87["n_runs"], **extra},
                         None if _v(fb, "value") is None else bool(25 <= fb["value"] <= 75),
                         "first t* with z < z_c (mean over seeds) in [25, 75]", "main",
                         note=None if _v(fb, "value") is not None else
                         "z never fell below z_c in these runs"))
    above = [p for p in phis if p >= 0.88]
    if above:
        per = [{"phi": p, "runs_below": _v(main[p], "z", "runs_below"),
                "n_runs": main[p]["n_runs"], "z_min": _v(main[p], "z", "z_min", "value")}
               for p in above]
        out.append(claim("z_above", "For φ ≥ 0.88, z > z_c for the entire run", "all runs",
                         per, all(d["runs_below"] == 0 for d in per),
                         "no run at φ ≥ 0.88 has a row with z < z_c", "main"))
    fine_note = None if fine else "needs the fine scan 0.870–0.880 to t* = 1000 (full mode)"
    fl = [p for p in sorted(fine) if p <= 0.8725]
    fh = [p for p in sorted(fine) if p >= 0.8765]
    fm = [p for p in sorted(fine) if 0.8725 < p < 0.8765]

    def zrow(p):
        from foamlab.analysis.runs import seed_mean

        sm = [smoothed_z_crossings(r) for r in runs
              if r["sweep"] == "fine" and abs(r["phi"] - p) < 1e-9]
        return {"phi": p, "runs_below": _v(fine[p], "z", "runs_below"),
                "runs_returning": _v(fine[p], "z", "runs_returning"),
                "n_runs": fine[p]["n_runs"],
                "first_below": _v(fine[p], "z", "first_below", "value"),
                "smoothed": {"runs_below": sum(x["first_below"] is not None for x in sm),
                             "runs_returning": sum(bool(x["returns_above"]) for x in sm),
                             "first_below": seed_mean([x["first_below"] for x in sm])["value"],
                             "fraction_below": seed_mean([x["fraction_below"]
                                                          for x in sm])["value"],
                             "n_runs": len(sm)}}

    out.append(claim("z_fine_below", "φ ≤ 0.872: z drops below z_c within t* = 1000",
                     "all runs", [zrow(p) for p in fl],
                     all(zrow(p)["runs_below"] == zrow(p)["n_runs"] for p in fl) if fl else None,
                     "every run at φ ≤ 0.872 has z < z_c at some t* ≤ 1000", "fine", fine_note))
    out.append(claim("z_fine_above", "φ ≥ 0.877: z stays above z_c to t* = 1000", "all runs",
                     [zrow(p) for p in fh],
                     all(zrow(p)["runs_below"] == 0 for p in fh) if fh else None,
                     "no run at φ ≥ 0.877 has a row with z < z_c (`smoothed`: z read as a "
                     "curve, the mean over the preceding 10 t*, not used for the verdict)",
                     "fine", fine_note))
    out.append(claim("z_fine_between", "0.873 ≤ φ ≤ 0.876: z fluctuates on either side of z_c",
                     "fluctuates", [zrow(p) for p in fm],
                     all((zrow(p)["runs_returning"] or 0) > 0 for p in fm) if fm else None,
                     "at each φ in [0.873, 0.876] some run goes below z_c and back above",
                     "fine", fine_note))
    # the radius PDF, in the runs that reached the scaling state (the rule of the α claims)
    pdf_an = analyses.get("all_phi") or analyses.get("main") or {}
    per, crossover = [], []
    for phi in sorted({_num(a.get("phi")) for a in pdf_an.get("runs", [])} - {None}):
        rs = [a for a in pdf_an.get("runs", []) if a.get("phi") == phi
              and _v(a, "radius_pdf", "ks", "value") is not None]
        ks = [_v(a, "radius_pdf", "ks") for a in rs if in_scaling_state(a)]
        early = [_v(a, "radius_pdf", "ks") for a in rs if not in_scaling_state(a)]
        if early:
            crossover.append(f"φ = {phi:g}: {sum(k.get('self_similar') is True for k in early)}"
                             f" of {len(early)} self-similar")
        if not ks:
            continue
        flags = [k.get("self_similar") for k in ks]
        ds = [k["value"] for k in ks]
        per.append({"phi": phi, "value": float(np.mean(ds)),
                    "stderr": float(np.std(ds, ddof=1) / math.sqrt(len(ds))) if len(ds) > 1
                    else None, "n": len(ks),
                    "runs_self_similar": sum(f is True for f in flags),
                    "pairs_above_5pct": sum(int(k.get("pairs_above_5pct") or 0) for k in ks),
                    "pairs": sum(len(k.get("pairs") or []) for k in ks),
                    "flag": None if any(f is None for f in flags) else all(flags)})
    note = ("runs not in the scaling state (α window ending before τc), not counted: "
            + ", ".join(crossover)) if crossover else None
    out.append(claim("pdf_self_similar", "The radius PDF of R/⟨R⟩ stops evolving in the scaling "
                     "state", "self-similar", per,
                     _all([d.pop("flag") for d in per], per) if per else None,
                     "in every run in the scaling state (" + SCALING_RULE.split(";")[0] +
                     "), the two-sample KS tests between every pair of snapshot ages in its α "
                     "window pass at a family-wise 5 % (no p below 0.05 / pairs, Bonferroni) "
                     "(value: the largest D, mean ± standard error over those runs; "
                     "pairs_above_5pct: pairs above their own uncorrected 5 % value)",
                     "all_phi (main + fine)" if analyses.get("all_phi") else "main",
                     note if per else "no run reached the scaling state"))
    per = _per_phi(main, lambda g: g.get("small_fraction"), phis)
    out.append(claim("pdf_small_bubbles", "Many small bubbles (rattlers) of size ≈ 0.1 R_max in "
                     "the scaling state", "qualitative (no number)", per, None,
                     "reported: the fraction of bubbles with R < 0.1 R_max inside the scaling "
                     "window", "main", "the paper gives no number to compare"))
    # G*
    probed = sorted({r["phi"] for r in runs if r["gstar"] and r["method"] == "pc2"})
    gphi = _nearest(probed, 0.878)
    mech_runs = [r for r in runs if r["method"] == "pc2" and r["gstar"]]
    shape = gstar_shape(mech_runs, gphi) if gphi else {"reason": "no G* spectra"}
    if gphi is not None:
        lo, hi = _v(shape, "slope_low", "value"), _v(shape, "slope_high", "value")
        out.append(claim("gstar_plateaus", f"G′ has a low-frequency plateau G0 and a "
                         f"high-frequency plateau G_aff (φ = 0.878; here φ = {gphi})",
                         "two plateaus", {k: shape.get(k) for k in
                                          ("slope_low", "slope_high", "g_low_over_g0",
                                           "g_high_over_g_aff", "n_spectra")},
                         None if lo is None else bool(abs(lo) < 0.1 and abs(hi) < 0.1),
                         "mean d ln G′/d ln ω over the 3 lowest and the 3 highest frequencies "
                         "both below 0.1 in size", "mechanics"))
        sc = dict(shape.get("slope_crossover") or {})
        sc["by_plateau_ratio"] = crossover_by_ratio(mech_runs)
        out.append(claim("gstar_sqrt", "G′ ∼ G″ ∼ ω^½ in the crossover near φc", 0.5, sc,
                         within(sc.get("value"), sc.get("stderr"), 0.5, 0.1),
                         "d ln G′/d ln ω where G′ = √(G0 G_aff): " + _rule(0.1) +
                         " (by_plateau_ratio, not used for the verdict: the same slope over "
                         "every trusted spectrum of the study, binned by G_aff/G0)",
                         "mechanics"))
        g0s, g2s = shape.get("g0_age_slope"), shape.get("g2_age_slope")
        agree = None
        if g0s and g2s:
            agree = bool(g0s["value"] + 2 * g0s["stderr"] < 0
                         and abs(g2s["value"]) < abs(g0s["value"]) / 2)
        out.append(claim("gstar_age", "G′ falls with age (σ_el ∝ t*^(−α)); G″ does not "
                         "(σ_visc ∝ t*^0)", {"G0_slope": -ALPHA_PAPER, "G2_slope": 0.0},
                         {"G0_slope": g0s, "G2_slope": g2s}, agree,
                         "slope of ln G0 against ln t* below 0 by 2σ, and |slope of ln G″ "
                         "(fixed ω) against ln t*| below half of G0's", "mechanics"))
    # τr
    mg = _groups(mech)
    per = []
    for p in sorted(mg):
        ex = [_v(a, "tau_r", "age_exponent") for a in (mech or {}).get("runs", [])
              if a.get("phi") == p]
        vals = [e["value"] for e in ex if _v(e, "value") is not None]
        if vals:
            per.append({"phi": p, "value": float(np.mean(vals)),
                        "stderr": float(np.std(vals, ddof=1) / math.sqrt(len(vals)))
                        if len(vals) > 1 else _v(ex[0], "stderr"), "n": len(vals)})
    out.append(claim("tau_r_age", "τr grows with age as t*^α", ALPHA_PAPER, per,
                     _all([within(d["value"], d["stderr"], ALPHA_PAPER, 0.1) for d in per], per)
                     if per else None, "slope of ln τr against ln t* (per run, mean over seeds): "
                     + _rule(0.1) + " at each φ", "mechanics",
                     "the paper's text also derives ω_r = 1/τr ∝ t*^α, which would make τr "
                     "fall with age: its Fig. 6a and its words say τr grows; we test growth "
                     "as t*^α" + ("" if per else "; no φ had 3 trusted τr")))
    col = _v(mech, "across", "tau_r_collapse") or {}
    ours = collapse_readings(mech, col)
    out.append(claim("tau_r_collapse", "τr Δφ^a against t* Δφ^a collapses, best a ≈ 0.55",
                     COLLAPSE_PAPER, ours,
                     within(ours.get("value"), ours.get("stderr"), COLLAPSE_PAPER, 0.1),
                     _rule(0.1) + " over every trusted τr, σ the larger of the fit's and the "
                     "bootstrap over runs (the paper: 0.45 also collapses φ < 0.95); "
                     "`after_induction` and `at_paper_phi_c` are other readings, not used for "
                     "the verdict", "mechanics", col.get("reason")))
    out += jamming_claims(jamming)
    return out


JAMMING_LITERATURE = {"phi_j": {"2": 0.84, "3": 0.64}, "pressure": 1.0, "z_excess": 0.5,
                      "g0": 0.5}
PHI_J_TOL = 0.01
JAMMING_EXP_TOL = 0.1


def _jamming_dims(jam: dict) -> list[dict]:
    """Claims from the jamming study's per-dimension results (``dims``: φ_J by pressure and
    by z, the exponents of p, z − z_c and G0 against φ − φ_J)."""
    out = []
    for d, res in sorted((jam.get("dims") or {}).items()):
        if not isinstance(res, dict):
            continue
        lit = res.get("literature") or {}
        src = lit.get("source")
        ref = _num(lit.get("phi_j")) or JAMMING_LITERATURE["phi_j"].get(str(d))
        for crit in ("pressure", "z"):
            q = _v(res, "phi_j", crit) or {}
            out.append(claim(f"jamming.phi_j_{d}d_{crit}", f"φ_J ≈ {ref} in {d}D (from "
                             f"{'p(φ)' if crit == 'pressure' else 'z(φ)'})", ref,
                             {k: q.get(k) for k in ("value", "stderr", "n_seeds")},
                             within(q.get("value"), q.get("stderr"), ref, PHI_J_TOL),
                             _rule(PHI_J_TOL) + " (the literature's value is for a 50:50 "
                             "1:1.4 bidisperse packing; ours is the model's Gaussian radii)",
                             "jamming", src))
        for key, text in (("z_excess", "z − z_c ∝ Δφ^½"), ("pressure", "p ∝ Δφ"),
                          ("g0", "G0 ∝ Δφ^½")):
            q = _v(res, "exponents", key) or {}
            ref = _num(lit.get(key)) or JAMMING_LITERATURE[key]
            out.append(claim(f"jamming.{key}_{d}d", f"{text} in {d}D", ref,
                             {k: q.get(k) for k in ("value", "stderr", "n_points", "window")},
                             within(q.get("value"), q.get("stderr"), ref, JAMMING_EXP_TOL),
                             _rule(JAMMING_EXP_TOL), "jamming", q.get("reason") or src))
    return out


def jamming_claims(jam: dict | None) -> list[dict]:
    """The jamming study's claims: its own ``claims`` list when it gives one, else one row
    saying why there is none."""
    if not isinstance(jam, dict):
        return [claim("jamming", "Jamming without coarsening (2D, 3D): φ_J, z − z_c ∝ Δφ^½, "
                      "p ∝ Δφ, G0 ∝ Δφ^½", "literature", None, None, "-", "jamming",
                      "no jamming summary")]
    rows = jam.get("claims")
    if isinstance(rows, list) and rows:
        out = []
        for r in rows:
            if isinstance(r, dict):
                out.append({**claim(f"jamming.{r.get('id', len(out))}", r.get("claim"),
                                    r.get("paper", r.get("literature")), r.get("ours"),
                                    r.get("agree"), r.get("criterion"), "jamming",
                                    r.get("note")), **{k: v for k, v in r.items() if k not in
                                                       ("id", "claim", "paper", "ours", "agree",
                                                        "criterion", "note")}})
        return out
    if isinstance(jam.get("dims"), dict) and jam["dims"]:
        return _jamming_dims(jam)
    return [claim("jamming", "Jamming without coarsening (2D, 3D)", "literature",
                  None, None, "-", "jamming", jam.get("reason") or jam.get("skipped")
                  or "the jamming summary has no claims list")]
