"""Energy minimisation at fixed radii: FIRE (Bitzek et al., PRL 97, 170201 (2006),
doi:10.1103/PhysRevLett.97.170201) on the elastic energy, to force balance.

Used where a state must be mechanically relaxed precisely — linear-response G* is taken about
a minimum — and overdamped dynamics converges too slowly near jamming. Arrays in, arrays out:
positions [n, dim] are relaxed in place; radii and box do not change.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .effects.elastic import elastic_forces
from .neighbors import PairList


@njit(cache=True)
def _fire_mix(v, f, alpha):
    """Return P = F.v and set v <- (1 - alpha) v + alpha |v| F/|F| (when P > 0)."""
    vf = v.reshape(-1)
    ff = f.reshape(-1)
    p = 0.0
    vv = 0.0
    fsq = 0.0
    for k in range(vf.shape[0]):
        p += ff[k] * vf[k]
        vv += vf[k] * vf[k]
        fsq += ff[k] * ff[k]
    if p > 0.0 and fsq > 0.0:
        scale = alpha * math.sqrt(vv / fsq)
        for k in range(vf.shape[0]):
            vf[k] = (1.0 - alpha) * vf[k] + scale * ff[k]
    return p


@njit(cache=True)
def _max_norm(f):
    best = 0.0
    for i in range(f.shape[0]):
        s = 0.0
        for k in range(f.shape[1]):
            s += f[i, k] * f[i, k]
        if s > best:
            best = s
    return math.sqrt(best)


def fire_relax(x, rad, box, f0, *, ftol=1e-10, dt=0.1, dt_max=1.0, max_steps=200_000,
               skin=None, tilt=0.0, stall_steps=None, stall_below=math.inf):
    """Relax positions ``x`` in place until the largest net force is below ``ftol * f0``.

    Returns ``(steps, max_force / f0, energy)``. Forces are the Durian elastic forces
    (docs/model.md §1); time units are those of unit mass and drag-free motion (FIRE's own).
    ``stall_steps``: also stop when the smallest largest-force seen has not halved within that
    many steps while the largest force is below ``stall_below * f0`` (FIRE has stalled close
    to a minimum; :mod:`foamlab.engine.relax` then takes Newton steps); ``None`` (default) runs
    to ``ftol`` or ``max_steps``.
    """
    rad = np.asarray(rad, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    pl = PairList(skin if skin is not None else 0.3 * float(rad.mean()))
    v = np.zeros_like(x)
    f = np.zeros_like(x)
    alpha, n_pos, energy = 0.1, 0, 0.0
    fmax = math.inf
    best, best_step = math.inf, 0
    for step in range(max_steps):
        pl.ensure(x, rad, box, tilt, wrap=True)
        r, d, s = pl.geometry(x, rad, box, tilt)
        f[:] = 0.0
        energy = elastic_forces(r, d, s, pl.pi, pl.pj, f0, f)
        fmax = _max_norm(f) / f0
        if fmax < ftol:
            return step, fmax, energy
        if stall_steps is not None:
            if fmax < 0.5 * best:
                best, best_step = fmax, step
            elif step - best_step >= stall_steps and fmax < stall_below:
                return step, fmax, energy
        if _fire_mix(v, f, alpha) > 0.0:
            n_pos += 1
            if n_pos > 5:
                dt = min(dt * 1.1, dt_max)
                alpha *= 0.99
        else:
            v[:] = 0.0
            dt *= 0.5
            alpha, n_pos = 0.1, 0
        v += dt * f
        x += dt * v
    return max_steps, fmax, energy
