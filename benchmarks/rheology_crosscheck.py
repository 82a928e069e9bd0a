"""Time-domain cross-check of the linear-response G*(omega) with the ``shear`` effect.

A relaxed jammed 2D packing (the paper's preparation protocol, docs/model.md §3: place at phi =
0.45,
compress, relax elastically; no coarsening) is driven by small-amplitude oscillatory
Lees–Edwards shear, ``gamma(t) = gamma0 sin(omega t)``, with the elastic and shear effects only.
Drag is relative to the affine flow, which is the ``damping="mean_field"`` model of
:func:`foamlab.engine.rheology.gstar_spectrum` (docs/model.md §4). After the transients (ten times
the
slowest relaxation time ``mu0/lambda_min`` of the non-affine modes, and at least two periods),
the ``shear_stress`` series is fitted to ``a + gamma0 (G' sin(omega t) + G'' cos(omega t))``
(:func:`foamlab.engine.rheology.fit_oscillatory_moduli`) over two whole periods, and
compared with the linear-response values at the same state.

Usage::

    .venv/bin/python benchmarks/rheology_crosscheck.py [--n 200] [--seed 2] [--phi 0.9]
        [--gamma0 1e-4] [--omega 0.002 0.01 0.05 0.2 1.0] [--plot docs/img/gstar_crosscheck.png]
        [--json out.json]

Prints a table of G', G'' (simulated and linear response) and their relative differences.
``--plot`` needs matplotlib (not a foamlab dependency).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

import foamlab
from foamlab.engine.rheology import fit_oscillatory_moduli, gstar_spectrum, response_matrices


def relaxed_packing(n: int, phi: float, seed: int, t_relax: float):
    """(positions [n, 2], radii [n], box [2], f0) after compress + elastic relaxation."""
    scene = {
        "name": "crosscheck preparation", "seed": seed, "dim": 2, "n": n, "phi": phi,
        "radius": {"mean": 0.006, "cv": 0.21},
        "integrator": {"method": "pc2", "tol": 1e-6},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic"], "until": {"t": t_relax}},
        ],
        "output": {"series_dt_star": None, "series_dt": None, "snapshots": 1},
    }
    snap = foamlab.run(scene).snapshots[-1]
    return snap["positions"], snap["radii"], snap["box"], float(snap["radii"].mean())


def slowest_rate(positions, radii, box, f0) -> float:
    """lambda_min / mu0: the slowest non-affine relaxation rate (mean-field drag, mu0 = 1)."""
    mats = response_matrices(positions, radii, box, f0=f0, damping="mean_field")
    lam = np.linalg.eigvalsh(mats.kpp.toarray())
    lam = lam[lam > 1e-9 * lam.max()]  # drop the translations (and any floppy mode)
    return float(lam.min())


def oscillate(positions, radii, box, *, gamma0, omega, t_fit, periods=2.0, tol=1e-6):
    """Run elastic + shear; returns (t, shear_stress, t_fit, summary)."""
    period = 2.0 * math.pi / omega
    t_end = t_fit + periods * period
    res = foamlab.run({
        "name": f"oscillatory shear omega={omega:g}",
        "initial": {"box": box.tolist(), "positions": positions.tolist(),
                    "radii": radii.tolist()},
        "integrator": {"method": "pc2", "tol": tol},
        "stages": [{"effects": ["elastic", "shear"],
                    "shear": {"gamma0": gamma0, "omega": omega}, "until": {"t": t_end}}],
        "output": {"series_dt_star": None, "series_dt": period / 64, "snapshots": 0},
    })
    return res.series["t"], res.series["shear_stress"], res.summary


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--phi", type=float, default=0.9)
    ap.add_argument("--t-relax", type=float, default=20000.0)
    ap.add_argument("--gamma0", type=float, default=1e-4)
    ap.add_argument("--omega", type=float, nargs="+", default=[0.002, 0.01, 0.05, 0.2, 1.0])
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--plot", default=None, help="write a PNG figure here (needs matplotlib)")
    ap.add_argument("--json", default=None, help="write the table and signals here")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    x, rad, box, f0 = relaxed_packing(args.n, args.phi, args.seed, args.t_relax)
    t_prep = time.perf_counter() - t0
    lam = slowest_rate(x, rad, box, f0)
    omegas = np.array(sorted(args.omega))
    spec = gstar_spectrum(x, rad, box, f0=f0, omega=omegas, damping="mean_field")
    print(f"# N={args.n} phi={args.phi} seed={args.seed}: prepared in {t_prep:.1f} s; "
          f"G0={spec.g0:.5g} G_aff={spec.g_aff:.5g} rattlers={spec.n_rattlers} "
          f"slowest relaxation time mu0/lambda_min={1 / lam:.4g}; gamma0={args.gamma0:g}")
    header = (f"{'omega':>8} {'G_sim':>11} {'G_lr':>11} {'rel':>9} "
              f"{'G2_sim':>11} {'G2_lr':>11} {'rel':>9} {'steps':>7} {'wall_s':>7}")
    print(header.replace("G_", "G'_").replace("G2_", "G''_"))
    rows, signals = [], {}
    for k, omega in enumerate(omegas):
        period = 2.0 * math.pi / omega
        t_fit = max(10.0 / lam, 2.0 * period)
        w0 = time.perf_counter()
        t, stress, summary = oscillate(x, rad, box, gamma0=args.gamma0, omega=float(omega),
                                       t_fit=t_fit, tol=args.tol)
        wall = time.perf_counter() - w0
        g1, g2 = fit_oscillatory_moduli(t, stress, gamma0=args.gamma0, omega=float(omega),
                                        t_from=t_fit)
        l1, l2 = float(spec.g_prime[k]), float(spec.g_double_prime[k])
        row = {"omega": float(omega), "g_prime_sim": g1, "g_prime_lr": l1,
               "rel_g_prime": g1 / l1 - 1.0, "g_double_prime_sim": g2, "g_double_prime_lr": l2,
               "rel_g_double_prime": g2 / l2 - 1.0, "t_fit": t_fit, "t_end": float(t[-1]),
               "steps": summary["integrator"]["accepted"], "wall_s": wall}
        rows.append(row)
        signals[float(omega)] = {"t": t.tolist(), "shear_stress": stress.tolist()}
        print(f"{omega:8.4g} {g1:11.6g} {l1:11.6g} {row['rel_g_prime']:9.1e} "
              f"{g2:11.6g} {l2:11.6g} {row['rel_g_double_prime']:9.1e} "
              f"{row['steps']:7d} {wall:7.1f}")
    worst = max(max(abs(r["rel_g_prime"]), abs(r["rel_g_double_prime"])) for r in rows)
    print(f"# largest relative difference: {worst:.2e}")
    out = {"n": args.n, "phi": args.phi, "seed": args.seed, "gamma0": args.gamma0,
           "g0": spec.g0, "g_aff": spec.g_aff, "slowest_rate": lam, "rows": rows}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({**out, "signals": signals}, fh)
    if args.plot:
        plot(args.plot, x, rad, box, f0, rows, signals, args.gamma0)
    return out


def plot(path, x, rad, box, f0, rows, signals, gamma0):
    """Two panels: the spectrum with the simulated points, and one stress signal with its fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.logspace(-4, 1, 120)
    mf = gstar_spectrum(x, rad, box, f0=f0, omega=grid, damping="mean_field")
    ct = gstar_spectrum(x, rad, box, f0=f0, omega=grid, damping="contact")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.3))
    ax.loglog(grid, mf.g_prime, "C0-", label="G' linear response (mean field)")
    ax.loglog(grid, mf.g_double_prime, "C1-", label="G'' linear response (mean field)")
    ax.loglog(grid, ct.g_prime, "C0:", lw=1, label="G' contact damping (not simulated)")
    ax.loglog(grid, ct.g_double_prime, "C1:", lw=1, label="G'' contact damping")
    om = [r["omega"] for r in rows]
    ax.loglog(om, [r["g_prime_sim"] for r in rows], "o", mfc="none", mec="C0", ms=9,
              mew=1.8, label="G' oscillatory shear run")
    ax.loglog(om, [r["g_double_prime_sim"] for r in rows], "s", mfc="none", mec="C1", ms=9,
              mew=1.8, label="G'' oscillatory shear run")
    ax.axhline(mf.g0, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel(r"$\omega$  [$\sigma_0/\mu_0$]")
    ax.set_ylabel(r"modulus  [$F_0$ / length]")
    ax.set_title(f"N = {len(rad)}, $\\gamma_0$ = {gamma0:g}")
    ax.legend(fontsize=7.5, loc="lower right")
    # one signal: the lowest frequency (the start-up transient is visible there)
    r = rows[0]
    sig = signals[r["omega"]]
    t, s = np.array(sig["t"]), np.array(sig["shear_stress"])
    w = r["omega"]
    offset = float(np.mean(s[t >= r["t_fit"]]))
    phase = w * t / (2 * math.pi)
    bx.axvspan(w * r["t_fit"] / (2 * math.pi), phase[-1], color="0.92", label="fit window")
    bx.plot(phase, (s - offset) / gamma0, "k-", lw=1.6, label="simulated stress")
    pred = r["g_prime_lr"] * np.sin(w * t) + r["g_double_prime_lr"] * np.cos(w * t)
    bx.plot(phase, pred, "C3--", lw=1.2,
            label=r"$G'\sin\omega t + G''\cos\omega t$ (linear response)")
    bx.plot(phase, r["g_prime_lr"] * np.sin(w * t), "C2:", lw=1,
            label=r"$G'\sin\omega t$ (in phase with the strain)")
    bx.set_xlabel("t / period")
    bx.set_ylabel(r"$(\sigma_{xy} - \bar\sigma_{xy}) / \gamma_0$")
    bx.set_title(f"$\\omega$ = {w:g}")
    amp = float(np.max(np.abs(pred)))
    bx.set_ylim(-2.0 * amp, 1.25 * amp)  # room for the legend below the signal
    bx.legend(fontsize=7.5, loc="lower center", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print(f"# figure written to {path}")


if __name__ == "__main__":
    main()
