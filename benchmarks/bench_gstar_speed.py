"""Old vs new G* solver, interleaved in one run (docs/rheology.md "Solvers", docs/benchmarks.md).

One spectrum = what ``gstar_spectrum`` solves: ``V G*`` at 60 log-spaced frequencies
(1e-5..10) plus the static modulus G0. Per packing, in turn and repeated ``--repeat`` times:

- ``old``: the complex-pole rational Krylov solver (``method="krylov_complex"``, complex
  SuperLU) and G0 by a real SuperLU of ``K_pp`` (the solver before the real-pole one);
- ``new/pardiso``: the real-pole rational Krylov solver on MKL PARDISO (needs the ``mkl``
  package: ``pip install foamlab[fast]``), G0 from its ``sigma = 0`` pole;
- ``new/scipy``: the same solver on SuperLU (the fallback that always works).

``--compare-tree PATH`` adds ``before/<backend>`` rows: the same solver from another source
tree (its ``backend/foamlab/engine/rheology``, loaded under another module name into this
process), each run right before the matching ``new/<backend>`` row, so that before and after
see the same machine load. ``--variants`` picks rows (e.g. ``before/pardiso new/pardiso``).

Wall time and process CPU time are both reported (a loaded machine inflates the wall time);
``rel_diff`` is the largest relative difference of G* from ``old`` over the grid, and of G0.

The cases (``--cases``) run on jittered lattices (``--packing lattice``, instant) or on relaxed
packings (``--packing relaxed``). After them comes one relaxed 2D N = 10^5 packing (``--skip-large``
leaves it out): random placement at phi = 0.9, FIRE to a largest force of 1e-6 F0 in three
stages, damped Newton (:func:`foamlab.engine.relax.newton_relax`) and FIRE to 1e-8 F0 (not the
probes' 1e-10: making it costs minutes, and the solver's cost does not depend on the last
digits). Relaxed packings are cached as ``.npz`` in ``--cache`` (made when absent; the figures in
docs/benchmarks.md used a 2D N = 10^5 packing that stopped after the FIRE stages, at 3.7e-5 F0).

    .venv/bin/python benchmarks/bench_gstar_speed.py --packing relaxed   # 3D 3000, 2D 3000/1e4/1e5
    .venv/bin/python benchmarks/bench_gstar_speed.py --quick         # the N = 3000 rows only
    .venv/bin/python benchmarks/bench_gstar_speed.py --skip-large    # without the 2D 1e5 row
    .venv/bin/python benchmarks/bench_gstar_speed.py --packing relaxed --cases 3:3000
    .venv/bin/python benchmarks/bench_gstar_speed.py --npz packing.npz   # positions, radii, box
    .venv/bin/python benchmarks/bench_gstar_speed.py --packing relaxed --compare-tree ../main \
        --variants before/pardiso new/pardiso --cases 2:10000 3:3000
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

try:
    from bench_gstar import OMEGA, lattice_packing, relaxed_packing
except ImportError:  # imported as benchmarks.bench_gstar_speed
    from benchmarks.bench_gstar import OMEGA, lattice_packing, relaxed_packing

try:
    from foamlab.engine import rheology
except ImportError:  # running from a source checkout that is not installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "backend"))
    from foamlab.engine import rheology

from foamlab.engine.rheology.blas import serial_blas
from foamlab.engine.rheology.direct import pardiso_available
from foamlab.engine.rheology.pencil import STATIC_CACHE, static_schur

DEFAULT_CASES = ((3, 3000), (2, 3000), (2, 10000))
#: The relaxed large packing: 2D, this many bubbles, largest force below LARGE_FTOL F0.
LARGE_N = 100_000
LARGE_FTOL = 1e-8


def large_relaxed_packing(n=LARGE_N, ftol=LARGE_FTOL, seed=0):
    """A relaxed 2D packing made cheaply (module doc); ``(positions, radii, box, max_force)``."""
    from foamlab.engine.minimize import fire_relax
    from foamlab.engine.prepare import generated_state
    from foamlab.engine.relax import newton_relax

    st = generated_state(seed, 2, n, 0.006, 0.21, 0.1, 0.9)
    f0 = float(st.rad.mean())
    for stage_tol in (1e-3, 1e-5, 1e-6):
        fire_relax(st.x, st.rad, st.box, f0, ftol=stage_tol, max_steps=20000)
    newton_relax(st.x, st.rad, st.box, f0, ftol=ftol, max_steps=40)
    _, fmax, _ = fire_relax(st.x, st.rad, st.box, f0, ftol=ftol, max_steps=20000)
    return st.x, st.rad, st.box, fmax


def cached_packing(cache, dim, n, packing):
    """``(positions, radii, box)``: lattices made at once; relaxed packings loaded from
    ``cache`` or made (:func:`bench_gstar.relaxed_packing`, or :func:`large_relaxed_packing`
    for the large 2D case) and saved there."""
    if packing == "lattice":
        return lattice_packing(n, dim)
    path = Path(cache) / f"relaxed_{dim}d_{n}.npz"
    if path.exists():
        with np.load(path) as f:
            return f["positions"], f["radii"], f["box"]
    if dim == 2 and n >= LARGE_N:
        x, radii, box, fmax = large_relaxed_packing(n)
    else:
        x, radii, box = relaxed_packing(n, dim)
        fmax = None
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, positions=x, radii=radii, box=box,
             max_force=np.nan if fmax is None else fmax)
    return x, radii, box


def machine() -> str:
    cpu = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{datetime.date.today().isoformat()}")


def load_tree_rheology(tree):
    """The ``engine.rheology`` package of the source tree ``tree`` as a separate module
    (``foamlab_compare_rheology``); its solver modules import each other relatively, the
    assembly it shares with this tree is not used."""
    import importlib.util

    pkgdir = Path(tree).resolve() / "backend" / "foamlab" / "engine" / "rheology"
    name = "foamlab_compare_rheology"
    spec = importlib.util.spec_from_file_location(name, pkgdir / "__init__.py",
                                                  submodule_search_locations=[str(pkgdir)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def one_spectrum(mats, variant, before=None):
    """``(gstar [60], g0, info, wall_s, cpu_s)`` for one solver variant (``before/...``: the
    rheology package ``before`` of :func:`load_tree_rheology`)."""
    if variant.startswith("before/"):
        pkg = before
        cache, schur = pkg.pencil.STATIC_CACHE, pkg.pencil.static_schur
        serial = pkg.blas.serial_blas
    else:
        pkg, cache, schur, serial = rheology, STATIC_CACHE, static_schur, serial_blas
    cache.pop(id(mats), None)
    info = {}
    c0, t0 = time.process_time(), time.perf_counter()
    if variant == "old":
        g = pkg.complex_modulus(mats, OMEGA, method="krylov_complex", info=info)
        with serial():
            g0 = schur(mats, backend="scipy") / mats.volume
    else:
        backend = variant.split("/")[1]
        g = pkg.complex_modulus(mats, OMEGA, method="krylov", backend=backend, info=info)
        with serial():
            g0 = schur(mats, backend=backend) / mats.volume
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cache.pop(id(mats), None)
    return g, g0, info, wall, cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the N = 3000 rows")
    parser.add_argument("--repeat", type=int, default=2, help="interleaved rounds per case")
    parser.add_argument("--packing", choices=("lattice", "relaxed"), default="lattice")
    parser.add_argument("--cases", nargs="*", default=None, help="dim:N ... (default: all)")
    parser.add_argument("--npz", nargs="*", default=None,
                        help="packings saved as .npz (positions, radii, box) instead of --cases")
    parser.add_argument("--damping", default="contact", choices=rheology.DAMPING_MODELS)
    parser.add_argument("--no-old-above", type=int, default=200000,
                        help="skip the old solver above this many bubbles")
    parser.add_argument("--skip-large", action="store_true",
                        help="leave out the relaxed 2D N = 1e5 packing")
    parser.add_argument("--cache", default="/tmp/foamlab_bench",
                        help="folder of cached relaxed packings (.npz)")
    parser.add_argument("--compare-tree", default=None,
                        help="source tree whose solver gives before/<backend> rows")
    parser.add_argument("--variants", nargs="*", default=None,
                        help="rows to run, in this order (default: all available)")
    parser.add_argument("--warm", action="store_true",
                        help="one untimed spectrum per variant on the first case (loads "
                             "the compiled kernels and libraries)")
    args = parser.parse_args(argv)
    cases = ([tuple(int(v) for v in c.split(":")) for c in args.cases] if args.cases
             else [c for c in DEFAULT_CASES if not args.quick or c[1] <= 3000])
    variants = ["old", "new/scipy"] + (["new/pardiso"] if pardiso_available() else [])
    before = None
    if args.compare_tree:
        before = load_tree_rheology(args.compare_tree)
        variants = ["old"] + [v for new in variants[1:] for v in (new.replace("new", "before"),
                                                                 new)]
    if args.variants:
        unknown = [v for v in args.variants if v not in variants]
        if unknown:
            parser.error(f"--variants: {unknown} not available (choose from {variants})")
        variants = list(args.variants)
    print(f"machine: {machine()}; load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"G* at {len(OMEGA)} frequencies {OMEGA[0]:g}..{OMEGA[-1]:g} + G0, damping "
          f"{args.damping}, packing {args.packing}; pardiso available: {pardiso_available()}")
    print(f"{'dim':>3} {'N':>7} {'packing':>8} {'dofs':>7} {'variant':>12} {'wall_s':>8} "
          f"{'cpu_s':>8} "
          f"{'poles':>5} {'basis':>5} {'direct':>6} {'rel_diff':>8} {'g0_diff':>8} {'load':>5}")
    rows = []
    cases = [(d, n, args.packing) for d, n in cases]
    if args.npz:
        cases = [(None, path, "npz") for path in args.npz]
    if (not args.skip_large and not args.quick and not args.npz
            and (2, LARGE_N, "relaxed") not in cases):
        cases.append((2, LARGE_N, "relaxed"))
    for index, (dim, n, packing) in enumerate(cases):
        if dim is None:  # a saved packing
            with np.load(n) as f:
                x, radii, box = f["positions"], f["radii"], f["box"]
            dim, n = x.shape[1], len(radii)
        else:
            x, radii, box = cached_packing(args.cache, dim, n, packing)
        mats = rheology.response_matrices(x, radii, box, f0=1.0, damping=args.damping)
        ref = None
        todo = [v for v in variants if v != "old" or n <= args.no_old_above]
        if args.warm and index == 0:
            for variant in todo:
                one_spectrum(mats, variant, before)
        for _ in range(args.repeat):
            for variant in todo:
                g, g0, info, wall, cpu = one_spectrum(mats, variant, before)
                if variant == todo[0]:
                    ref = ref or (g, g0)
                diff = float(np.max(np.abs(g - ref[0]) / np.abs(ref[0])))
                g0_diff = abs(g0 - ref[1]) / max(abs(ref[1]), 1e-300)
                row = {"dim": dim, "n": len(radii), "packing": packing, "dofs": mats.n_dofs,
                       "variant": variant,
                       "wall_s": wall, "cpu_s": cpu, "poles": len(info.get("poles", [])),
                       "basis": info.get("basis_size", 0),
                       "direct": info.get("direct_solves", 0), "rel_diff": diff,
                       "g0_diff": g0_diff, "load": os.getloadavg()[0]}
                rows.append(row)
                print(f"{dim:>3} {row['n']:>7} {packing:>8} {row['dofs']:>7} {variant:>12} "
                      f"{wall:>8.3f} "
                      f"{cpu:>8.3f} {row['poles']:>5} {row['basis']:>5} {row['direct']:>6} "
                      f"{diff:>8.1e} {g0_diff:>8.1e} {row['load']:>5.1f}", flush=True)
    return rows


if __name__ == "__main__":
    main()
