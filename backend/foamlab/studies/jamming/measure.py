"""The measures of one jamming point at its relaxed minimum: contact number of the
non-rattlers, rattler fraction, virial pressure and energy (docs/model.md §2 definitions).

A point's run (:func:`foamlab.studies.jamming.point_scene`) places the bubbles and takes one
G* probe, which relaxes a copy of the state to a stable minimum (FIRE, Newton, saddle check:
``foamlab.engine.relax.relax_to_minimum``) and linearises about it; the run's own series row
is of the unrelaxed placement. :func:`measure_point` repeats that relaxation on the run's
snapshot with the probe's settings (deterministic: the same input gives the same bits, so it
is the same minimum; ``same_state`` checks the largest force and energy against the G*
record) and writes what the series would show there to ``jamming.json`` in the point's
folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...engine.neighbors import PairList
from ...engine.observables import contact_statistics, rattler_analysis
from ...engine.relax import relax_to_minimum

MEASURE_JSON = "jamming.json"


def measure_state(x, rad, box, f0, *, tilt=0.0, ftol=1e-10, check_stability=True,
                  max_pushes=4) -> dict:
    """Relax ``x`` (in place) and measure the minimum (module doc); ``f0`` = σ0 <R_in>."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    rad = np.asarray(rad, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    dim = x.shape[1]
    rep = relax_to_minimum(x, rad, box, f0, ftol=ftol, tilt=tilt,
                           check_stability=check_stability, max_pushes=max_pushes)
    n = x.shape[0]
    pl = PairList(0.3 * float(rad.mean()))
    pl.ensure(x, rad, box, tilt, wrap=True)
    r, d, s = pl.geometry(x, rad, box, tilt)
    mask, _area, energy, vtr, _vxy = contact_statistics(r, d, s, pl.pi, pl.pj, rad, f0)
    keep, z, rf = rattler_analysis(n, pl.pi[mask], pl.pj[mask], dim)
    vbox = float(np.prod(box))
    pressure = float(vtr / (dim * vbox))
    r_mean = float(rad.mean())
    vol = np.pi * rad**2 if dim == 2 else 4.0 / 3.0 * np.pi * rad**3
    return {"z": float(z), "rattler_fraction": float(rf), "n_non_rattlers": int(keep.sum()),
            "contacts": int(mask.sum()), "pressure": pressure,
            "p_hat": pressure * (2.0 * r_mean) ** (dim - 1) / f0,
            "energy": float(energy), "phi_measured": float(vol.sum() / vbox),
            "backbone": bool(keep.any()), "max_force": float(rep.max_force),
            "converged": bool(rep.converged), "min_eigenvalue": rep.min_eigenvalue,
            "fire_steps": int(rep.fire_steps), "newton_steps": int(rep.newton_steps),
            "pushes": int(rep.pushes), "relax_energy": float(rep.energy), "reason": rep.reason}


def measure_point(folder) -> dict:
    """Measure one point's run folder (module doc), write ``jamming.json``, return it."""
    folder = Path(folder)
    scene = json.loads((folder / "scene.json").read_text())
    summary = json.loads((folder / "summary.json").read_text())
    snaps = sorted((folder / "snapshots").glob("snapshot_*.npz"))
    if not snaps:
        raise ValueError(f"{folder}: no snapshot to measure")
    with np.load(snaps[-1]) as z:
        x, rad, box = z["positions"].copy(), z["radii"].copy(), z["box"].copy()
        tilt = float(z["tilt"]) if "tilt" in z else 0.0
    f0 = float(scene.get("physics", {}).get("sigma0", 1.0)) * float(summary["r_in"])
    probe = (scene.get("probes") or {}).get("gstar") or {}
    out = measure_state(x, rad, box, f0, tilt=tilt, ftol=float(probe.get("relax_ftol", 1e-10)),
                        check_stability=bool(probe.get("stability_check", True)),
                        max_pushes=int(probe.get("max_pushes", 4)))
    out["same_state"] = None
    gpath = folder / "gstar.json"
    if gpath.is_file():
        recs = json.loads(gpath.read_text())
        rel = (recs[-1].get("relaxed") or {}) if recs else {}
        if rel:
            out["same_state"] = bool(rel.get("max_force_over_f0") == out["max_force"]
                                     and rel.get("energy") == out["relax_energy"])
    (folder / MEASURE_JSON).write_text(json.dumps(out, indent=1))
    return out
