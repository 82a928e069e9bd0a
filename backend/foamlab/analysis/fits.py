"""The fitting tools of the analysis (pure numpy/scipy; docs/analysis.md states every rule).

- :func:`power_fit`: least squares of ``ln y`` on ``ln x`` (slope, its standard error);
- :func:`local_slopes` and :func:`scaling_window`: the local slope d ln y / d ln t on a
  log-spaced grid and the rule that picks the scaling window from it;
- :func:`windowed_exponent`: the exponent on a window, with the error from the residuals
  and from moving the window's ends;
- :func:`crossing_time`: the first time a series crosses a level (interpolated in log);
- :func:`fit_divergence`: ``tau = A (phi - phi_c)^(-beta)`` (profile over phi_c, then
  nonlinear least squares with covariance);
- :func:`collapse_exponent`: the exponent ``a`` that collapses ``tau Δφ^a`` against
  ``t Δφ^a`` best (a stated cost) and its uncertainty from the cost's curvature.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# the window rule's defaults (docs/analysis.md, "The scaling window")
HALF_WIDTH_DEC = 0.15   # local slope: least squares over t*·10^(±0.15), i.e. 0.3 decades
PER_DECADE = 20         # grid of local-slope centres per decade of t*
BAND = 0.05             # stationary: every local slope within ±BAND of the window's mean
SLOPE_MIN = 0.1         # growing: every local slope ≥ this (excludes the induction plateau)
MIN_SPAN_DEC = 0.3      # shortest acceptable window, decades
SHIFT_DEC = 0.1         # the window's ends moved by ×10^(±0.1) for the window error
N_FLOOR = 50            # the window ends before N falls below this (finite size)


def _f(v) -> float | None:
    """A JSON number: None for NaN/inf/None."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def nofit(reason: str, **extra) -> dict:
    """A fitted quantity that could not be fitted: value and stderr null, and why."""
    return {"value": None, "stderr": None, **extra, "reason": reason}


def power_fit(x, y) -> dict | None:
    """Least squares ``ln y = c + s ln x`` over the points with x, y > 0: ``{"slope",
    "stderr", "intercept", "n_points"}``; stderr from the residuals (None with 2 points);
    None with fewer than 2 usable points or one x."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    lx, ly = np.log(x[ok]), np.log(y[ok])
    n = lx.size
    if n < 2 or np.ptp(lx) == 0:
        return None
    mx = lx.mean()
    sxx = float(((lx - mx) ** 2).sum())
    slope = float(((lx - mx) * (ly - ly.mean())).sum() / sxx)
    icpt = float(ly.mean() - slope * mx)
    stderr = None
    if n > 2:
        res = ly - (icpt + slope * lx)
        stderr = math.sqrt(float((res ** 2).sum()) / (n - 2) / sxx)
    return {"slope": slope, "stderr": stderr, "intercept": icpt, "n_points": int(n)}


def local_slopes(t, y, t_lo: float, t_hi: float, *, half_width_dec: float = HALF_WIDTH_DEC,
                 per_decade: int = PER_DECADE) -> tuple[np.ndarray, np.ndarray]:
    """The local slope d ln y / d ln t at log-spaced centres ``g`` from ``t_lo·10^h`` to
    ``t_hi·10^-h`` (h = half_width_dec): the least-squares slope of ``ln y`` on ``ln t`` over
    the rows with ``g·10^-h ≤ t ≤ g·10^h`` (NaN where fewer than 3 rows). Returns
    ``(g, slope)``; empty arrays when the range is shorter than one window."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    a, b = math.log10(t_lo) + half_width_dec, math.log10(t_hi) - half_width_dec
    if not (math.isfinite(a) and math.isfinite(b)) or b < a:
        return np.empty(0), np.empty(0)
    m = max(int(math.floor((b - a) * per_decade)) + 1, 1)
    g = np.logspace(a, a + (m - 1) / per_decade, m)
    s = np.full(m, np.nan)
    f = 10.0 ** half_width_dec
    for i, c in enumerate(g):
        sel = (t >= c / f) & (t <= c * f)
        if sel.sum() >= 3:
            fit = power_fit(t[sel], y[sel])
            if fit is not None:
                s[i] = fit["slope"]
    return g, s


def scaling_window(g: np.ndarray, s: np.ndarray, *, band: float = BAND,
                   slope_min: float = SLOPE_MIN, min_span_dec: float = MIN_SPAN_DEC
                   ) -> tuple[float, float] | None:
    """The rule: the longest run of consecutive grid centres whose local slopes are all
    ≥ ``slope_min`` and all within ±``band`` of their mean (max − min ≤ 2·band); the window
    is ``[g_first, g_last]`` of that run (later wins a tie). None when the longest such run
    spans less than ``min_span_dec`` decades."""
    best = None
    n = len(g)
    for i in range(n):
        if not (np.isfinite(s[i]) and s[i] >= slope_min):
            continue
        lo = hi = s[i]
        for j in range(i, n):
            if not (np.isfinite(s[j]) and s[j] >= slope_min):
                break
            lo, hi = min(lo, s[j]), max(hi, s[j])
            if hi - lo > 2 * band:
                break
            span = math.log10(g[j] / g[i])
            if best is None or span >= best[0]:
                best = (span, g[i], g[j])
    if best is None or best[0] < min_span_dec - 1e-12:
        return None
    return float(best[1]), float(best[2])


def windowed_exponent(t, y, window: tuple[float, float], bounds: tuple[float, float], *,
                      shift_dec: float = SHIFT_DEC, sign: float = 1.0) -> dict | None:
    """``sign`` × the slope of ``ln y`` on ``ln t`` over the rows in ``window``, with
    ``stderr_fit`` (residuals), ``stderr_window`` (standard deviation of the slopes with
    each end moved by ×10^(−shift, 0, +shift), clipped to ``bounds``: 9 fits) and
    ``stderr`` = their quadrature sum. None when the window holds < 3 rows."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    t0, t1 = window
    sel = (t >= t0) & (t <= t1)
    fit = power_fit(t[sel], y[sel])
    if fit is None or fit["n_points"] < 3:
        return None
    f = 10.0 ** shift_dec
    variants = []
    for a in (t0 / f, t0, t0 * f):
        for b in (t1 / f, t1, t1 * f):
            a2, b2 = max(a, bounds[0]), min(b, bounds[1])
            if b2 <= a2:
                continue
            m = (t >= a2) & (t <= b2)
            v = power_fit(t[m], y[m])
            if v is not None and v["n_points"] >= 3:
                variants.append(v["slope"])
    sw = float(np.std(variants)) if len(variants) > 1 else 0.0
    sf = fit["stderr"] or 0.0
    return {"value": sign * fit["slope"], "stderr": math.hypot(sf, sw),
            "stderr_fit": fit["stderr"], "stderr_window": sw,
            "n_variants": len(variants), "n_points": fit["n_points"],
            "window": [float(t0), float(t1)], "prefactor": math.exp(fit["intercept"])}


def crossing_time(t, y, level: float, *, rising: bool) -> float | None:
    """The first time ``y`` reaches ``level`` (``y ≥ level`` if rising, ``y ≤ level``
    otherwise): ``ln t`` interpolated linearly in ``ln y`` between the two rows around the
    crossing (linear in t and y when a bracketing value is ≤ 0); the row's t if the first
    row already satisfies it; None if never."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    prev = None
    for ti, yi in zip(t, y, strict=True):
        if not (math.isfinite(ti) and math.isfinite(yi)):
            continue
        hit = yi >= level if rising else yi <= level
        if hit:
            if prev is None or prev[1] == yi:
                return float(ti)
            t0, y0 = prev
            if min(t0, ti, y0, yi, level) > 0:
                u = (math.log(level) - math.log(y0)) / (math.log(yi) - math.log(y0))
                return float(math.exp(math.log(t0) + u * (math.log(ti) - math.log(t0))))
            return float(t0 + (level - y0) * (ti - t0) / (yi - y0))
        prev = (ti, yi)
    return None


def _profile(phi: np.ndarray, ltau: np.ndarray, w: np.ndarray, grid: np.ndarray):
    """Weighted linear least squares of ln tau on −ln(phi − phi_c) at every phi_c of
    ``grid`` at once: (residual sums of squares, intercepts, slopes beta)."""
    x = -np.log(phi[None, :] - grid[:, None])
    sw = w.sum()
    mx = (x * w).sum(axis=1) / sw
    my = float((ltau * w).sum() / sw)
    dx = x - mx[:, None]
    sxx = (w * dx ** 2).sum(axis=1)
    beta = (w * dx * (ltau - my)).sum(axis=1) / sxx
    icpt = my - beta * mx
    res = ltau[None, :] - (icpt[:, None] + beta[:, None] * x)
    return (w * res ** 2).sum(axis=1), icpt, beta


def fit_divergence(phi: Sequence[float], tau: Sequence[float],
                   tau_err: Sequence[float | None] | None = None, *,
                   min_points: int = 4) -> dict:
    """Fit ``tau = A (phi - phi_c)^(-beta)`` to points with finite tau > 0, in log:
    minimise Σ w (ln tau − ln A + beta ln(phi − phi_c))² with w = (tau/err)² where errors are
    given (else 1). phi_c is first located on a grid below min(phi) (the profile: linear
    least squares at each phi_c), then all three parameters are refined by
    ``scipy.optimize.curve_fit``; the errors are its covariance scaled by the residuals.
    Returns ``{"phi_c": {...}, "beta": {...}, "amplitude", "n_points", "chi2_dof", ...}``, or
    values null with a reason (too few points, phi_c at the edge of the search range)."""
    from scipy.optimize import curve_fit

    phi = np.asarray(phi, dtype=np.float64)
    tau = np.asarray([np.nan if v is None else v for v in tau], dtype=np.float64)
    err = (np.asarray([np.nan if v is None else v for v in tau_err], dtype=np.float64)
           if tau_err is not None else np.full(phi.shape, np.nan))
    ok = np.isfinite(phi) & np.isfinite(tau) & (tau > 0)
    phi, tau, err = phi[ok], tau[ok], err[ok]
    n = int(phi.size)
    base = {"n_points": n, "model": "tau_c = A (phi - phi_c)^(-beta)",
            "phi": phi.tolist(), "tau_c": tau.tolist()}
    if n < min_points or np.unique(phi).size < 3:
        why = (f"{n} φ groups with a finite τc; the fit of 3 parameters needs at least "
               f"{min_points} (distinct φ ≥ 3)")
        return {**base, "phi_c": nofit(why), "beta": nofit(why), "amplitude": None,
                "reason": why}
    rel = err / tau
    weighted = bool(np.all(np.isfinite(rel) & (rel > 0)))
    w = 1.0 / rel ** 2 if weighted else np.ones_like(tau)
    w = w / w.mean()
    ltau = np.log(tau)
    span = float(phi.max() - phi.min())
    pmin = float(phi.min())
    grid = pmin - span * np.geomspace(1e-4, 3.0, 400)
    ssr, icpts, betas = _profile(phi, ltau, w, grid)
    k = int(np.argmin(ssr))
    edge = k in (0, len(grid) - 1)
    pc0 = float(grid[k])
    coef = (float(icpts[k]), float(betas[k]))

    def model(p, lna, beta, pc):
        return lna - beta * np.log(np.maximum(p - pc, 1e-300))

    sigma = 1.0 / np.sqrt(w)
    try:
        popt, pcov = curve_fit(model, phi, ltau, p0=[coef[0], coef[1], pc0], sigma=sigma,
                               bounds=([-np.inf, -np.inf, pmin - 10 * span - 1.0],
                                       [np.inf, np.inf, pmin - 1e-9]), maxfev=20000)
        perr = np.sqrt(np.clip(np.diag(pcov), 0, np.inf)) if n > 3 else [None] * 3
    except (RuntimeError, ValueError) as exc:  # pragma: no cover - profile start is good
        why = f"the nonlinear fit did not converge ({exc})"
        return {**base, "phi_c": nofit(why), "beta": nofit(why), "amplitude": None,
                "reason": why}
    res = (ltau - model(phi, *popt)) / sigma
    chi2 = float((res ** 2).sum())
    out = {**base, "weighted": weighted,
           "phi_c": {"value": float(popt[2]), "stderr": _f(perr[2])},
           "beta": {"value": float(popt[1]), "stderr": _f(perr[1])},
           "amplitude": float(math.exp(popt[0])),
           "chi2_dof": chi2 / (n - 3) if n > 3 else None, "reason": None}
    if edge:
        why = ("the best φc lies at the edge of the search range below min(φ): the data "
               "show no divergence")
        out["phi_c"] = nofit(why, value_at_edge=pc0)
        out["beta"] = nofit(why)
        out["reason"] = why
    return out


def collapse_cost(a: float, groups: list[tuple[float, np.ndarray, np.ndarray]],
                  degree: int = 2) -> float:
    """The spread of the collapsed curves: with X = ln(t Δφ^a), Y = ln(tau Δφ^a) of every
    point of every group, the residual variance Σ(Y − P(X))² / (n − degree − 1) about the
    least-squares polynomial P of ``degree`` through all points together."""
    xs, ys = [], []
    for dphi, t, tau in groups:
        la = a * math.log(dphi)
        xs.append(np.log(t) + la)
        ys.append(np.log(tau) + la)
    x, y = np.concatenate(xs), np.concatenate(ys)
    coef = np.polyfit(x, y, degree)
    res = y - np.polyval(coef, x)
    return float((res ** 2).sum() / (x.size - degree - 1))


def collapse_costs(a_values, groups: list[tuple[float, np.ndarray, np.ndarray]],
                   degree: int = 2) -> np.ndarray:
    """:func:`collapse_cost` at every ``a`` of ``a_values`` at once (the least-squares
    polynomials by their normal equations in X centred and scaled per ``a``)."""
    a = np.asarray(a_values, dtype=np.float64)[:, None]
    la = np.concatenate([np.full(t.size, math.log(d)) for d, t, _ in groups])
    x0 = np.concatenate([np.log(t) for _, t, _ in groups])
    y0 = np.concatenate([np.log(tau) for _, _, tau in groups])
    x = x0[None, :] + a * la[None, :]
    y = y0[None, :] + a * la[None, :]
    x = x - x.mean(axis=1, keepdims=True)
    sc = np.abs(x).max(axis=1, keepdims=True)
    x = x / np.where(sc > 0, sc, 1.0)
    v = np.stack([x ** k for k in range(degree + 1)], axis=2)          # (na, n, p)
    coef = np.linalg.solve(np.einsum("anp,anq->apq", v, v),
                           np.einsum("anp,an->ap", v, y)[:, :, None])[:, :, 0]
    res = y - np.einsum("anp,ap->an", v, coef)
    return (res ** 2).sum(axis=1) / (x0.size - degree - 1)


def collapse_exponent(groups: list[tuple[float, Sequence[float], Sequence[float]]], *,
                      a_range: tuple[float, float] = (0.0, 2.0), degree: int = 2,
                      refine: bool = True) -> dict:
    """The exponent ``a`` minimising :func:`collapse_cost` over ``a_range`` (grid of step
    0.01, then a bounded scalar minimisation), with ``stderr`` from the curvature of the
    residual sum of squares S(a) = cost·(n − p): σ_a = sqrt(2 s² / S''(a*)), s² = cost(a*)
    (the Δχ² = 1 rule with the variance estimated from the residuals). ``groups``: per φ,
    (Δφ > 0, ages t, relaxation times tau), points with t, tau > 0."""
    from scipy.optimize import minimize_scalar

    gs = []
    for dphi, t, tau in groups:
        t = np.asarray(t, dtype=np.float64)
        tau = np.asarray(tau, dtype=np.float64)
        ok = np.isfinite(t) & np.isfinite(tau) & (t > 0) & (tau > 0)
        if dphi is not None and dphi > 0 and ok.sum() >= 1:
            gs.append((float(dphi), t[ok], tau[ok]))
    n = sum(g[1].size for g in gs)
    base = {"n_groups": len(gs), "n_points": n, "degree": degree,
            "cost": "residual variance of ln(τr Δφ^a) about one polynomial in ln(t* Δφ^a)",
            "a_range": list(a_range)}
    if len(gs) < 2 or n < degree + 3:
        return {**base, **nofit(f"{len(gs)} φ groups with Δφ > 0 and {n} trusted τr "
                                f"points: the collapse needs 2 groups and {degree + 3} "
                                "points")}
    grid = np.arange(a_range[0], a_range[1] + 1e-9, 0.01)
    costs = collapse_costs(grid, gs, degree)
    k = int(np.argmin(costs))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best = float(grid[k])
    if refine and hi > lo:
        r = minimize_scalar(lambda a: collapse_cost(a, gs, degree), bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-6})
        if r.success and r.fun <= costs[k]:
            best = float(r.x)
    c0 = collapse_cost(best, gs, degree)
    dof = n - degree - 1
    h = 0.01
    s2 = (collapse_cost(best + h, gs, degree) - 2 * c0
          + collapse_cost(best - h, gs, degree)) * dof / h ** 2
    stderr = math.sqrt(2 * c0 / s2) if s2 > 0 else None
    out = {**base, "value": best, "stderr": stderr, "cost_min": c0,
           "cost_at_0": float(costs[0]), "scan": {"a": grid[::5].round(4).tolist(),
                                                   "cost": costs[::5].tolist()},
           "reason": None}
    if best <= a_range[0] + 1e-6 or best >= a_range[1] - 1e-6:
        out["reason"] = "the best a lies at the edge of the scanned range"
    if stderr is None:
        out["reason"] = "the cost is flat at its minimum: a is not determined"
    return out
