"""The measures of one jamming point at its relaxed minimum (docs/jamming.md).

A point's run (:func:`foamlab.studies.jamming.point_scene`) only places the bubbles: its
snapshot is the random placement at φ. :func:`measure_state` then does what a G* probe of that
state does — relax it at frozen radii to a stable minimum with the probe's function and
defaults (``foamlab.engine.relax.relax_to_minimum``: FIRE, Newton, saddle check and push-off;
largest force < ``ftol`` F0), take the spectrum there (``foamlab.engine.rheology.gstar_spectrum``)
and the record's trust fields (``foamlab.engine.probes.record_flags``: ``converged``,
``unjammed``, ``shear_stable``, ``reason``) — and adds what the series would show at that
minimum (docs/model.md §2 definitions): the contact number ``z`` of the non-rattlers, the
rattler fraction, the virial pressure and the energy. One relaxation serves both, so z, p and
G0 are measured on the same state (a probe in the scene would relax a copy the run never
writes out, and the series row is of the unrelaxed placement).

:func:`measure_point` does this for a point's run folder and writes ``jamming.json`` there.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ...engine.neighbors import PairList
from ...engine.observables import contact_statistics, rattler_analysis
from ...engine.probes import record_flags
from ...engine.relax import relax_to_minimum
from ...engine.rheology import gstar_spectrum

MEASURE_JSON = "jamming.json"
OMEGA = (1e-4, 1.0)  # the spectrum's grid (only G0 and G_aff are used)


MAX_STEPS = 200_000  # the FIRE budget of the relaxation (relax_to_minimum's default)


def measure_state(x, rad, box, f0, *, tilt=0.0, ftol=1e-10, max_steps=MAX_STEPS,
                  check_stability=True, max_pushes=4, mu0=1.0) -> dict:
    """Relax a copy of ``x`` and measure the minimum (module doc); ``f0`` = σ0 <R_in>;
    ``max_steps`` the FIRE steps the relaxation may take in all (raise it for the points
    nearest φ_J, whose relaxation time diverges). Returns a JSON-able dict (keys:
    docs/jamming.md, "Per-point measures")."""
    max_steps = check_max_steps(max_steps)
    t0 = time.perf_counter()
    x = np.array(x, dtype=np.float64, order="C")
    rad = np.asarray(rad, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    dim = x.shape[1]
    rep = relax_to_minimum(x, rad, box, f0, ftol=ftol, tilt=tilt, max_steps=max_steps,
                           check_stability=check_stability, max_pushes=max_pushes)
    n = x.shape[0]
    pl = PairList(0.3 * float(rad.mean()))
    pl.ensure(x, rad, box, tilt, wrap=True)
    r, d, s = pl.geometry(x, rad, box, tilt)
    mask, _area, energy, vtr, _vxy = contact_statistics(r, d, s, pl.pi, pl.pj, rad, f0)
    keep, z, rf = rattler_analysis(n, pl.pi[mask], pl.pj[mask], dim)
    vbox = float(np.prod(box))
    pressure = float(vtr / (dim * vbox))
    vol = np.pi * rad**2 if dim == 2 else 4.0 / 3.0 * np.pi * rad**3
    spec = gstar_spectrum(x, rad, box, f0=f0, omega=np.array(OMEGA), damping="contact",
                          tilt=tilt, mu0=mu0)
    flags = record_flags(rep, spec)
    return {"z": float(z), "rattler_fraction": float(rf), "n_non_rattlers": int(keep.sum()),
            "contacts": int(mask.sum()), "pressure": pressure,
            "p_hat": pressure * (2.0 * float(rad.mean())) ** (dim - 1) / f0,
            "energy": float(energy), "phi_measured": float(vol.sum() / vbox),
            "backbone": bool(keep.any()), "ftol": float(ftol), "max_steps": max_steps,
            "g0": float(spec.g0), "g_aff": float(spec.g_aff), "n_rattlers": int(spec.n_rattlers),
            "solver": spec.solver, **flags, "wall_s": time.perf_counter() - t0}


def check_max_steps(max_steps) -> int:
    """``max_steps`` as an int ≥ 1, else a ValueError naming it."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) \
            or int(max_steps) < 1:
        raise ValueError(f"max_steps: the FIRE step budget must be an integer >= 1 "
                         f"(got {max_steps!r})")
    return int(max_steps)


def point_input(folder) -> tuple[dict, dict]:
    """``(arrays, options)`` of a point's run folder for :func:`measure_state`."""
    folder = Path(folder)
    scene = json.loads((folder / "scene.json").read_text())
    summary = json.loads((folder / "summary.json").read_text())
    snaps = sorted((folder / "snapshots").glob("snapshot_*.npz"))
    if not snaps:
        raise ValueError(f"{folder}: no snapshot to measure")
    with np.load(snaps[-1]) as z:
        arrays = {"x": z["positions"].copy(), "rad": z["radii"].copy(), "box": z["box"].copy()}
        tilt = float(z["tilt"]) if "tilt" in z else 0.0
    phys = scene.get("physics", {})
    f0 = float(phys.get("sigma0", 1.0)) * float(summary["r_in"])
    return arrays, {"f0": f0, "tilt": tilt, "mu0": float(phys.get("mu0", 1.0))}


def measure_arrays(arrays: dict, opts: dict) -> dict:
    """:func:`measure_state` on the output of :func:`point_input` (top-level: picklable)."""
    return measure_state(arrays["x"], arrays["rad"], arrays["box"], **opts)


def measure_point(folder, *, ftol: float = 1e-10, max_steps: int = MAX_STEPS) -> dict:
    """Measure one point's run folder (module doc), write ``jamming.json``, return it."""
    arrays, opts = point_input(folder)
    out = measure_arrays(arrays, {**opts, "ftol": ftol, "max_steps": max_steps})
    (Path(folder) / MEASURE_JSON).write_text(json.dumps(out, indent=1))
    return out
