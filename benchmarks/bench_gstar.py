"""Benchmark of the G*(omega) solver (docs/model.md §4): 60 log-spaced frequencies per spectrum.

Packings are built quickly, not relaxed (the linear-response solver does not need a relaxed
state to run): a jittered triangular lattice in 2D and a jittered FCC lattice in 3D, radii
Gaussian with cv 0.05 scaled to 5 % nearest-neighbour overlap, centres jittered by 0.02 of the
lattice spacing. Contacts come from ``foamlab.engine.neighbors.contact_pairs`` when present.

    .venv/bin/python benchmarks/bench_gstar.py            # full table (N up to 10^5)
    .venv/bin/python benchmarks/bench_gstar.py --quick    # N = 3000 rows only
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

try:
    from foamlab.engine import rheology
    from foamlab.engine.geometry import gas_fraction
except ImportError:  # running from a source checkout that is not installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "backend"))
    from foamlab.engine import rheology
    from foamlab.engine.geometry import gas_fraction

OMEGA = np.logspace(-5, 1, 60)
PACKING_NOTE = ("jittered lattice (2D triangular / 3D FCC), cv 0.05, 5% overlap, "
                "jitter 0.02 a, not relaxed")


def lattice_packing(n, dim, seed=0, cv=0.05, overlap=0.05, jitter=0.02):
    """``(positions [n', dim], radii [n'], box [dim])`` with ``n'`` close to ``n``."""
    rng = np.random.default_rng(seed)
    if dim == 2:
        nx = max(2, int(round(math.sqrt(n * math.sqrt(3) / 2))))
        ny = max(2, 2 * int(round(n / nx / 2)))
        i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        x = np.stack([i + 0.5 * (j % 2), j * math.sqrt(3) / 2], axis=-1).reshape(-1, 2)
        box = np.array([nx, ny * math.sqrt(3) / 2])
        spacing = 1.0
    else:
        m = max(2, int(round((n / 4) ** (1 / 3))))
        cell = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
        g = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
        x = (g[:, None, :] + cell[None, :, :]).reshape(-1, 3)
        box = np.full(3, float(m))
        spacing = 1.0 / math.sqrt(2.0)
    x = x.astype(np.float64) + jitter * spacing * rng.standard_normal(x.shape)
    radii = 0.5 * spacing * (1.0 + overlap) * rng.normal(1.0, cv, len(x))
    return np.mod(x, box), radii, box


def relaxed_packing(n, dim, seed=0):
    """A foam packing made by the engine: random placement at phi (0.9 in 2D, 0.72 in 3D),
    relaxed to force balance by FIRE (largest net force < 1e-10 F0), as the G* probes do.
    Lengths in the engine's box units (radii ~0.006); returns ``(positions, radii, box)``."""
    from foamlab.engine.minimize import fire_relax
    from foamlab.engine.prepare import generated_state

    st = generated_state(seed, dim, n, 0.006, 0.21, 0.1, 0.9 if dim == 2 else 0.72)
    fire_relax(st.x, st.rad, st.box, float(st.rad.mean()), ftol=1e-10)
    return st.x, st.rad, st.box


def bench_one(n, dim, damping, omega=OMEGA, check=False, seed=0, packing="lattice"):
    """Time one spectrum; returns a dict row."""
    if packing == "relaxed":
        x, radii, box = relaxed_packing(n, dim, seed=seed)
    else:
        x, radii, box = lattice_packing(n, dim, seed=seed)
    t0 = time.perf_counter()
    pairs, rij = rheology.find_contacts(x, radii, box)
    t1 = time.perf_counter()
    mats = rheology.response_matrices(x, radii, box, f0=1.0, damping=damping, pairs=pairs,
                                      rij=rij)
    t2 = time.perf_counter()
    gstar = rheology.complex_modulus(mats, omega, method="auto")
    t3 = time.perf_counter()
    spec = rheology.gstar_spectrum(x, radii, box, f0=1.0, omega=omega[:1], damping=damping,
                                   pairs=pairs, rij=rij)
    row = {
        "dim": dim,
        "n": len(radii),
        "phi": round(gas_fraction(radii, box), 3),
        "damping": damping,
        "n_contacts": mats.n_contacts,
        "n_rattlers": mats.n_rattlers,
        "n_omega": len(omega),
        "t_contacts_s": t1 - t0,
        "t_assemble_s": t2 - t1,
        "t_solve_s": t3 - t2,
        "t_total_s": t3 - t0,
        "g0": spec.g0,
        "g_prime_max_omega": float(gstar[-1].real),
        "packing": PACKING_NOTE if packing == "lattice" else
        "engine packing: random placement, FIRE to a largest force < 1e-10 F0",
    }
    if check:  # exactness against one LU per frequency, on every tenth frequency
        ref = rheology.complex_modulus(mats, omega[::10], method="lu")
        row["max_rel_err_vs_lu"] = float(np.max(np.abs(gstar[::10] - ref) / np.abs(ref)))
    return row


def main(argv=None):
    """Run the benchmark; returns the list of result rows (also printed as a table)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the N = 3000 rows")
    parser.add_argument("--check", action="store_true", help="compare with one LU per omega")
    parser.add_argument("--relaxed", action="store_true",
                        help="engine-made relaxed packings (N = 10^3, 10^4, 10^5 in 2D)")
    args = parser.parse_args(argv)
    if args.relaxed:
        rows = []
        for n in (1000, 10000, 100000):
            row = bench_one(n, 2, "contact", check=args.check and n <= 10000,
                            packing="relaxed")
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()},
                  flush=True)
            rows.append(row)
        return rows
    cases = [(3000, 2, "contact"), (3000, 2, "mean_field"), (3000, 3, "contact"),
             (3000, 3, "mean_field")]
    if not args.quick:
        cases += [(1000, 2, "contact"), (10000, 2, "contact"), (100000, 2, "contact")]
    rheology.complex_modulus(  # warm-up (imports, first LU)
        rheology.response_matrices(*lattice_packing(100, 2), f0=1.0), OMEGA[:8])
    rows = []
    print(f"G*(omega), {len(OMEGA)} frequencies {OMEGA[0]:g}..{OMEGA[-1]:g}; packing: "
          f"{PACKING_NOTE}")
    head = (f"{'dim':>3} {'N':>7} {'phi':>6} {'damping':>10} {'contacts':>9} {'ratt':>5} "
            f"{'contacts_s':>10} {'assemble_s':>10} {'solve_s':>8} {'total_s':>8}")
    if args.check:
        head += f" {'rel_err':>8}"
    print(head)
    for n, dim, damping in cases:
        row = bench_one(n, dim, damping, check=args.check)
        rows.append(row)
        line = (f"{row['dim']:>3} {row['n']:>7} {row['phi']:>6.3f} {damping:>10} "
                f"{row['n_contacts']:>9} {row['n_rattlers']:>5} {row['t_contacts_s']:>10.3f} "
                f"{row['t_assemble_s']:>10.3f} {row['t_solve_s']:>8.3f} {row['t_total_s']:>8.3f}")
        if args.check:
            line += f" {row['max_rel_err_vs_lu']:>8.1e}"
        print(line, flush=True)
    return rows


if __name__ == "__main__":
    main()
