"""Jamming of the bubble model without coarsening (docs/jamming.md): the jamming point φ_J
and the scaling of pressure, contact number and static shear modulus above it,

    p ∝ Δφ,   z − z_c ∝ Δφ^½,   G0 ∝ Δφ^½,   Δφ = φ − φ_J,  z_c = 2D

(O'Hern, Silbert, Liu & Nagel, Phys. Rev. E 68, 011306 (2003), for harmonic repulsion).

Input: the points of a jamming sweep, each a dict (:func:`load_points` reads them from sweep
folders) with ``dim``, ``seed``, ``phi`` and the measures of the relaxed packing: ``z`` (mean
contact number of the non-rattlers, rattlers removed as in the series, docs/model.md §2),
``pressure`` (virial, F0/length^(D-1)), ``p_hat`` (the same made dimensionless,
``pressure (2<R>)^(D-1) / F0``, about the typical force over F0), ``g0`` and ``g_aff`` (from the
G* record) with the record's trust flags, and ``jammed``.

Every fitted quantity is a dict ``{"value", "stderr", ...}`` plus what it was fitted on
(``rule``, ``window``, ``n_points``); where a fit is impossible ``value`` is ``None`` and
``reason`` says why. Pure numpy/scipy: nothing here runs a simulation.

The fit rules (stated, not chosen by eye):

* **unconverged** points (the relaxation did not reach a stable minimum with largest force
  below ``ftol``: ``converged`` false) are left out of every fit and listed.
* **jammed**: the relaxed packing keeps a rigid backbone (non-rattlers left, G* record not
  ``unjammed``) and ``p_hat`` > :data:`P_HAT_JAMMED` (far above the residual pressure of a
  packing relaxed to 1e-10 F0, far below that of the smallest Δφ swept).
* **φ_J from p** (per seed): p is linear in φ just above jamming. Least squares
  ``p = a (φ − φ_J)`` on the seed's jammed points with ``φ ≤ φ_min + window`` (``φ_min`` its
  lowest jammed φ, ``window`` = :data:`P_WINDOW`); at least 3 points (else its 3 lowest jammed
  points). φ_J = −intercept/slope, its standard error from the fit covariance (delta method).
  An estimate below the seed's highest unjammed φ is reported as it is and flagged.
* **φ_J from z** (per seed): ``z − 2D = A (φ − φ_J)^b`` by nonlinear least squares
  (scipy ``curve_fit``) on the seed's jammed points with Δφ_p ≤ :data:`FIT_DMAX`; φ_J, A, b
  with their covariance errors.
* **Seeds combined**: mean ± standard error over seeds of the per-seed values (each seed is an
  independent packing with its own φ_J; the spread over seeds is the finite-N width).
* **Exponents**: Δφ = φ − φ_J^p(seed) (each point against its own seed's φ_J), a straight line
  in log–log on the points with :data:`FIT_DMIN` ≤ Δφ ≤ :data:`FIT_DMAX` (p; z − z_c; G0 of
  trusted records only: ``converged``, ``shear_stable``, not ``unjammed``; the others are
  counted in ``excluded``). ``stderr`` is the larger of the least-squares standard error and
  the bootstrap over seeds (seeds resampled with replacement, refitted, standard deviation).
* **G0** (``g0``): G0 of a finite packing has a tail towards 0 (states close to a shear
  instability), so its exponent is that of the ensemble mean: the mean G0 in bins of a
  quarter decade of Δφ (:data:`G0_BINS` per decade), a line of log ⟨G0⟩ on the bins' mean
  log Δφ; ``g0_pointwise`` is the line through log G0 of each point, for comparison.
* **Against the pressure** (``z_excess_vs_p``, ``g0_vs_p``): the same line of log(z − z_c)
  and log G0 on log ``p_hat`` for :data:`PHAT_FIT` (2e-4 ≤ p_hat ≤ 4e-2, about the Δφ window):
  no φ_J estimate enters, so an error of φ_J cannot bias these (expected ½ each, as p ∝ Δφ).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

P_HAT_JAMMED = 1e-7
P_WINDOW = 0.04
FIT_DMIN = 5e-4
FIT_DMAX = 0.1
PHAT_FIT = (2e-4, 4e-2)
G0_BINS = 4
N_BOOT = 200
LITERATURE = {
    "phi_j": {2: 0.84, 3: 0.64},
    "pressure": 1.0,
    "z_excess": 0.5,
    "g0": 0.5,
    "source": "O'Hern, Silbert, Liu, Nagel, Phys. Rev. E 68, 011306 (2003)",
}


def _null(reason: str, **extra) -> dict:
    return {"value": None, "stderr": None, "reason": reason, **extra}


def _f(v) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


# ----------------------------------------------------------------------------- loading

def _point_from_folder(folder: Path, row: dict | None = None) -> dict:
    """One point's measures from its run folder (``jamming.json`` written by the study's
    relaxation; without it, the last series row, marked ``relaxed: false``)."""
    scene = json.loads((folder / "scene.json").read_text())
    dim = int(scene.get("dim", 2))
    summary = {}
    if (folder / "summary.json").is_file():
        summary = json.loads((folder / "summary.json").read_text())
    rec = {"dim": dim, "seed": int(scene.get("seed", 0)), "phi": float(scene["phi"]),
           "n": int(scene.get("n", 0)), "folder": str(folder)}
    if row is not None:
        rec["label"] = row.get("label")
    meas = None
    if (folder / "jamming.json").is_file():
        meas = json.loads((folder / "jamming.json").read_text())
        meas["relaxed"] = True
    elif (folder / "series.csv").is_file():
        import csv

        with open(folder / "series.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        last = rows[-1] if rows else {}
        r_in = float(summary.get("r_in") or scene.get("radius", {}).get("mean", 1.0))
        f0 = float(scene.get("physics", {}).get("sigma0", 1.0)) * r_in
        p = float(last.get("pressure", "nan"))
        meas = {"z": float(last.get("z", "nan")), "pressure": p,
                "p_hat": p * (2 * r_in) ** (dim - 1) / f0,
                "rattler_fraction": float(last.get("rattler_fraction", "nan")),
                "energy": float(last.get("energy", "nan")), "phi_measured":
                float(last.get("phi", "nan")), "backbone": float(last.get("z", 0)) > 0,
                "relaxed": False}
    rec.update(meas or {})
    g = []
    if (folder / "gstar.json").is_file():
        g = json.loads((folder / "gstar.json").read_text())
    if meas and "g0" in meas:  # the study's own record of the measured minimum
        rec.update({"g0": _f(meas.get("g0")), "g_aff": _f(meas.get("g_aff")),
                    "gstar_converged": bool(meas.get("converged")),
                    "gstar_unjammed": bool(meas.get("unjammed")),
                    "gstar_shear_stable": bool(meas.get("shear_stable", True)),
                    "gstar_reason": meas.get("reason")})
    elif g:
        r = g[-1]
        rec.update({"g0": _f(r.get("g0")), "g_aff": _f(r.get("g_aff")),
                    "gstar_converged": bool(r.get("converged")),
                    "gstar_unjammed": bool(r.get("unjammed")),
                    "gstar_shear_stable": bool(r.get("shear_stable", True)),
                    "gstar_max_force": _f(r.get("max_force")),
                    "gstar_reason": r.get("reason")})
    rec["jammed"] = is_jammed(rec)
    return rec


def is_jammed(rec: dict) -> bool:
    """The module doc's rule: a backbone, not G*-unjammed, ``p_hat`` > P_HAT_JAMMED."""
    ph = rec.get("p_hat")
    if ph is None or not np.isfinite(ph) or ph <= P_HAT_JAMMED:
        return False
    if rec.get("gstar_unjammed"):
        return False
    return bool(rec.get("backbone", True))


def load_points(*sweep_dirs) -> list[dict]:
    """The points of one or more sweep folders (``sweep.json`` + ``points/``) as dicts."""
    out = []
    for d in sweep_dirs:
        d = Path(d)
        doc = json.loads((d / "sweep.json").read_text())
        for row in doc.get("points", []):
            if row.get("status") != "completed":
                continue
            out.append(_point_from_folder(d / row["run"], row))
    return out


# ----------------------------------------------------------------------------- fits

def fit_phi_j_pressure(phi, p, *, window: float = P_WINDOW, min_points: int = 3) -> dict:
    """φ_J from ``p = a (φ − φ_J)`` on jammed points (module doc's rule). ``phi``, ``p``: the
    jammed points of one packing family (one seed) or pooled."""
    phi, p = np.asarray(phi, float), np.asarray(p, float)
    ok = np.isfinite(phi) & np.isfinite(p) & (p > 0)
    phi, p = phi[ok], p[ok]
    if phi.size < 2:
        return _null(f"{phi.size} jammed point(s); a line needs at least 2", n_points=int(phi.size))
    order = np.argsort(phi)
    phi, p = phi[order], p[order]
    sel = phi <= phi[0] + window
    if sel.sum() < min_points:
        sel = np.zeros(phi.size, bool)
        sel[:min(min_points, phi.size)] = True
    x, y = phi[sel], p[sel]
    n = x.size
    a_mat = np.vstack([x, np.ones(n)]).T
    coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    slope, icpt = float(coef[0]), float(coef[1])
    if slope <= 0:
        return _null("p does not increase with φ on the window", n_points=int(n))
    phij = -icpt / slope
    if n > 2:
        resid = y - a_mat @ coef
        s2 = float(resid @ resid) / (n - 2)
        cov = s2 * np.linalg.inv(a_mat.T @ a_mat)
        # phij = -b/a: gradient (b/a², -1/a)
        gvec = np.array([icpt / slope**2, -1.0 / slope])
        se = float(math.sqrt(max(gvec @ cov @ gvec, 0.0)))
    else:
        se = None
    return {"value": phij, "stderr": se, "slope": slope, "n_points": int(n),
            "window": [float(x.min()), float(x.max())],
            "rule": f"least squares p = a (phi - phi_J) on the jammed points with "
                    f"phi <= phi_min + {window:g} (at least {min_points})"}


def fit_phi_j_z(phi, z, dim: int, *, phi_j_guess: float | None = None,
                dmax: float = FIT_DMAX) -> dict:
    """φ_J, A, b from ``z − 2D = A (φ − φ_J)^b`` (nonlinear least squares) on jammed points
    with φ − φ_J(guess) ≤ ``dmax``."""
    from scipy.optimize import curve_fit

    phi, z = np.asarray(phi, float), np.asarray(z, float)
    ok = np.isfinite(phi) & np.isfinite(z)
    phi, z = phi[ok], z[ok]
    zc = 2.0 * dim
    lo = float(phi.min()) if phi.size else 0.0
    guess = phi_j_guess if phi_j_guess is not None and phi_j_guess < lo else lo - 1e-3
    sel = phi - guess <= dmax
    phi, z = phi[sel], z[sel]
    if phi.size < 4:
        return _null(f"{phi.size} jammed point(s) in the window; the 3-parameter fit needs "
                     "at least 4", n_points=int(phi.size))

    def model(x, pj, a, b):
        return zc + a * np.clip(x - pj, 1e-12, None) ** b

    lo = float(phi.min())
    try:
        popt, pcov = curve_fit(model, phi, z, p0=[guess, 3.0, 0.5],
                               bounds=([lo - 0.1, 1e-6, 0.05], [lo, 1e3, 3.0]), maxfev=20000)
    except (RuntimeError, ValueError) as exc:
        return _null(f"fit failed: {exc}", n_points=int(phi.size))
    err = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
    wnd = [float(phi.min()), float(phi.max())]
    rule = f"curve_fit z - {zc:g} = A (phi - phi_J)^b on the jammed points with " \
           f"phi - phi_J <= {dmax:g}"
    return {"value": float(popt[0]), "stderr": _f(err[0]),
            "A": {"value": float(popt[1]), "stderr": _f(err[1])},
            "b": {"value": float(popt[2]), "stderr": _f(err[2])},
            "n_points": int(phi.size), "window": wnd, "rule": rule}


def _binned(lx, y, per_decade):
    """Arithmetic means of ``y`` and of ``log x`` in bins of ``1/per_decade`` decades."""
    k = np.floor(lx / math.log(10.0) * per_decade).astype(int)
    bx, by = [], []
    for b in np.unique(k):
        sel = k == b
        m = float(y[sel].mean())
        if m > 0:
            bx.append(float(lx[sel].mean()))
            by.append(math.log(m))
    return np.array(bx), np.array(by)


def _line(lx, ly):
    a_mat = np.vstack([lx, np.ones(lx.size)]).T
    coef, *_ = np.linalg.lstsq(a_mat, ly, rcond=None)
    se = None
    if lx.size > 2:
        resid = ly - a_mat @ coef
        cov = float(resid @ resid) / (lx.size - 2) * np.linalg.inv(a_mat.T @ a_mat)
        se = float(math.sqrt(max(cov[0, 0], 0.0)))
    return float(coef[0]), float(coef[1]), se


def fit_power_law(x, y, groups=None, *, xmin: float = FIT_DMIN, xmax: float = FIT_DMAX,
                  n_boot: int = N_BOOT, seed: int = 0, bins_per_decade: float | None = None
                  ) -> dict:
    """Exponent of ``y ∝ x^e``: a line in log–log on ``xmin ≤ x ≤ xmax``.
    Pointwise (``bins_per_decade`` None): log y of each point with ``y > 0``. Binned: the
    arithmetic mean of y (all points, also y ≤ 0) in bins of ``1/bins_per_decade`` decades of
    x, against the mean log x of the bin — the exponent of the ensemble mean ⟨y⟩, not of
    ⟨log y⟩, for a quantity with a tail towards 0 (G0). ``groups`` (e.g. the seed of each
    point) enables the bootstrap over groups; ``stderr`` is the larger of the least-squares
    and the bootstrap standard error."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    g = np.zeros(x.size, int) if groups is None else np.asarray(groups)
    ok = np.isfinite(x) & np.isfinite(y) & (x >= xmin) & (x <= xmax)
    if bins_per_decade is None:
        ok &= y > 0
    x, y, g = x[ok], y[ok], g[ok]
    lx = np.log(x) if x.size else x

    def reduce(idx):
        if bins_per_decade is None:
            return lx[idx], np.log(y[idx])
        return _binned(lx[idx], y[idx], bins_per_decade)

    bx, by = reduce(np.arange(x.size))
    what = "points" if bins_per_decade is None else "bins"
    if bx.size < 3 or np.ptp(bx) <= 0:
        return _null(f"{bx.size} {what} with {xmin:g} <= x <= {xmax:g} and a positive "
                     "value; a log-log line needs at least 3 distinct", n_points=int(x.size))
    slope, icpt, se_ls = _line(bx, by)
    ug = np.unique(g)
    se_boot = None
    if ug.size >= 2 and n_boot > 0:
        rng = np.random.default_rng(seed)
        est = []
        for _ in range(n_boot):
            pick = rng.choice(ug, ug.size, replace=True)
            idx = np.concatenate([np.flatnonzero(g == k) for k in pick])
            qx, qy = reduce(idx)
            if qx.size < 2 or np.ptp(qx) <= 0:
                continue
            est.append(np.polyfit(qx, qy, 1)[0])
        if len(est) >= 10:
            se_boot = float(np.std(est, ddof=1))
    ses = [s for s in (se_ls, se_boot) if s is not None]
    how = "log y of each point" if bins_per_decade is None else \
        f"log of the mean y in bins of 1/{bins_per_decade:g} decade"
    return {"value": slope, "stderr": max(ses) if ses else None,
            "stderr_fit": se_ls, "stderr_bootstrap": se_boot,
            "prefactor": float(math.exp(icpt)), "n_points": int(x.size),
            "n_bins": None if bins_per_decade is None else int(bx.size),
            "n_groups": int(ug.size), "window": [float(x.min()), float(x.max())],
            "rule": f"least squares of {how} on log x, {xmin:g} <= x <= {xmax:g}; "
                    "stderr = max(fit, bootstrap over seeds)"}


def _mean_se(vals) -> dict:
    v = np.array([x for x in vals if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return _null("no seed gave a value", n_seeds=0)
    se = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else None
    return {"value": float(v.mean()), "stderr": se, "n_seeds": int(v.size),
            "spread": float(np.std(v, ddof=1)) if v.size > 1 else None,
            "rule": "mean over seeds, stderr = standard deviation / sqrt(seeds)"}


# ----------------------------------------------------------------------------- analysis

def analyse_jamming(points: list[dict], dim: int, *, window: float = P_WINDOW,
                    dmin: float = FIT_DMIN, dmax: float = FIT_DMAX) -> dict:
    """The whole analysis of one dimension's points (module doc): φ_J by p and by z per seed
    and combined, the exponents of p, z − z_c and G0, the points with their Δφ."""
    allp = [dict(p) for p in points if int(p["dim"]) == dim]
    if not allp:
        return {"dim": dim, "reason": "no points", "points": []}
    # a point whose relaxation did not reach a stable minimum is not used at all (counted)
    unconv = [p for p in allp if p.get("converged") is False]
    pts = [p for p in allp if p.get("converged") is not False]
    seeds = sorted({int(p["seed"]) for p in pts})
    zc = 2.0 * dim
    per_seed = {}
    for s in seeds:
        sp_ = sorted((p for p in pts if int(p["seed"]) == s), key=lambda q: q["phi"])
        jam = [p for p in sp_ if p["jammed"]]
        unj = [p["phi"] for p in sp_ if not p["jammed"]]
        fp = fit_phi_j_pressure([p["phi"] for p in jam], [p["pressure"] for p in jam],
                                window=window)
        if fp["value"] is not None:
            below = [u for u in unj if u < min(q["phi"] for q in jam)]
            fp["highest_unjammed_phi"] = max(below) if below else None
            fp["consistent"] = bool(not below or max(below) <= fp["value"] + 1e-12)
        fz = fit_phi_j_z([p["phi"] for p in jam], [p["z"] for p in jam], dim,
                         phi_j_guess=fp["value"], dmax=dmax)
        per_seed[s] = {"phi_j_pressure": fp, "phi_j_z": fz, "n_points": len(sp_),
                       "n_jammed": len(jam)}
        for p in sp_:
            pj = fp["value"]
            p["dphi"] = None if pj is None else float(p["phi"] - pj)
    pj_p = _mean_se([per_seed[s]["phi_j_pressure"]["value"] for s in seeds])
    pj_z = _mean_se([per_seed[s]["phi_j_z"]["value"] for s in seeds])
    b_z = _mean_se([(per_seed[s]["phi_j_z"].get("b") or {}).get("value") for s in seeds])

    jam = [p for p in pts if p["jammed"] and p.get("dphi") is not None and p["dphi"] > 0]
    dphi = np.array([p["dphi"] for p in jam])
    grp = np.array([int(p["seed"]) for p in jam])
    exps = {
        "pressure": fit_power_law(dphi, [p["pressure"] for p in jam], grp, xmin=dmin,
                                  xmax=dmax),
        "z_excess": fit_power_law(dphi, [p["z"] - zc for p in jam], grp, xmin=dmin,
                                  xmax=dmax),
    }
    trusted = [p for p in jam if p.get("g0") is not None and p.get("gstar_converged")
               and p.get("gstar_shear_stable") and not p.get("gstar_unjammed")]
    g0args = ([p["dphi"] for p in trusted], [p["g0"] for p in trusted],
              [int(p["seed"]) for p in trusted])
    g0fit = fit_power_law(*g0args, xmin=dmin, xmax=dmax, bins_per_decade=G0_BINS)
    exps["g0_pointwise"] = fit_power_law(*g0args, xmin=dmin, xmax=dmax)
    g0fit["excluded"] = {
        "not_converged": sum(1 for p in jam if p.get("g0") is not None
                             and not p.get("gstar_converged")),
        "shear_unstable": sum(1 for p in jam if p.get("gstar_converged")
                              and not p.get("gstar_shear_stable")),
        "no_record": sum(1 for p in jam if p.get("g0") is None),
    }
    exps["g0"] = g0fit
    # against the pressure instead of Δφ: no φ_J estimate enters (z − z_c ∝ p^½, G0 ∝ p^½)
    alljam = [p for p in pts if p["jammed"]]
    exps["z_excess_vs_p"] = fit_power_law(
        [p["p_hat"] for p in alljam], [p["z"] - zc for p in alljam],
        [int(p["seed"]) for p in alljam], xmin=PHAT_FIT[0], xmax=PHAT_FIT[1])
    tr_all = [p for p in alljam if p.get("g0") is not None and p.get("gstar_converged")
              and p.get("gstar_shear_stable") and not p.get("gstar_unjammed")]
    exps["g0_vs_p"] = fit_power_law(
        [p["p_hat"] for p in tr_all], [p["g0"] for p in tr_all],
        [int(p["seed"]) for p in tr_all], xmin=PHAT_FIT[0], xmax=PHAT_FIT[1],
        bins_per_decade=G0_BINS)
    exps["z_excess_from_z_fit"] = b_z
    # the fit's parameters per seed, keyed by seed as text (JSON)
    return {
        "dim": dim, "z_c": zc, "n": sorted({int(p["n"]) for p in pts}), "seeds": seeds,
        "n_points": len(pts), "n_jammed": sum(1 for p in pts if p["jammed"]),
        "n_unconverged": len(unconv),
        "unconverged": [{k: p.get(k) for k in ("seed", "phi", "max_force", "reason")}
                        for p in unconv],
        "phi_j": {"pressure": pj_p, "z": pj_z},
        "exponents": exps,
        "per_seed": {str(s): per_seed[s] for s in seeds},
        "literature": {"phi_j": LITERATURE["phi_j"][dim], "pressure": 1.0, "z_excess": 0.5,
                       "g0": 0.5, "source": LITERATURE["source"]},
        "rules": {"jammed": f"backbone left after rattler removal, G* record not unjammed, "
                            f"p_hat > {P_HAT_JAMMED:g}",
                  "window": window, "dphi_fit": [dmin, dmax]},
        "points": [{k: p.get(k) for k in POINT_FIELDS} for p in
                   sorted(pts + unconv, key=lambda q: (q["seed"], q["phi"]))],
    }


POINT_FIELDS = ("dim", "n", "seed", "phi", "dphi", "jammed", "converged", "z", "pressure",
                "p_hat", "rattler_fraction", "energy", "g0", "g_aff", "gstar_unjammed",
                "gstar_shear_stable", "max_force", "fire_steps", "newton_steps", "ftol")


def points_csv(points: list[dict]) -> str:
    """The points as CSV (columns :data:`POINT_FIELDS`; missing values empty)."""
    lines = [",".join(POINT_FIELDS)]
    for p in points:
        cells = []
        for k in POINT_FIELDS:
            v = p.get(k)
            if v is None:
                cells.append("")
            elif isinstance(v, bool):
                cells.append("1" if v else "0")
            elif isinstance(v, float):
                cells.append(f"{v:.10g}")
            else:
                cells.append(str(v))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"
