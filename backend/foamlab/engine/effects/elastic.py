"""Elastic effect: Durian's harmonic overlap repulsion with overdamped drag.

Pair law (docs/model.md §1, Durian PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
``U_ij = (F0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``; force on i along ``-n`` of magnitude
``f = F0 (1 - d/s)`` (:mod:`foamlab.engine.laws`). Overdamped motion
``mu0 dx_i/dt = sum_j F_ij``: the stage's dynamics applies the drag.
"""

from __future__ import annotations

from numba import njit

from ..laws import harmonic_energy, harmonic_force, overlap
from .base import Effect, Evaluation


@njit(cache=True)
def scaled_elastic_forces(r, d, s, pi, pj, f0, drag, out):
    """Add ``F_i / drag`` to out [n, dim] for every listed pair (r_ij [p, dim], d [p],
    s = R_i + R_j [p]); return the total elastic energy (of the forces F, not scaled).

    ``drag = mu0`` gives the overdamped velocities: the division is folded into the force
    constant ``F0/drag`` once per call, so the mobility costs no pass of its own, and the
    trajectories keep their bits (dividing the summed forces instead changes the last bit of a
    velocity, and a coarsening run amplifies it into another history: 10% apart in z and N at
    t* = 20 for 300 bubbles, measured). Branch-free over the listed pairs (a pair out of contact
    contributes exactly 0, :func:`foamlab.engine.laws.overlap`). Coincident centres (d = 0) are
    pushed apart along +x (a deterministic choice).
    """
    dim = out.shape[1]
    c = f0 / drag
    energy = 0.0
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        dq = d[q]
        sq = s[q]
        xi = overlap(dq, sq)
        energy += harmonic_energy(xi, sq, f0)
        if dq > 1e-14 * sq:
            g = harmonic_force(xi, c) / dq
            # components written out: a loop over dim measured 1.5x slower in 2D
            gx = g * r[q, 0]
            gy = g * r[q, 1]
            out[i, 0] -= gx
            out[i, 1] -= gy
            out[j, 0] += gx
            out[j, 1] += gy
            if dim == 3:
                gz = g * r[q, 2]
                out[i, 2] -= gz
                out[j, 2] += gz
        else:
            out[i, 0] -= harmonic_force(xi, c)
            out[j, 0] += harmonic_force(xi, c)
    return energy


@njit(cache=True)
def elastic_forces(r, d, s, pi, pj, f0, f):
    """Add the Durian forces ``F_i`` to f [n, dim] (arguments as in
    :func:`scaled_elastic_forces`); return the elastic energy."""
    return scaled_elastic_forces(r, d, s, pi, pj, f0, 1.0, f)


class Elastic(Effect):
    """Harmonic overlap forces; records the elastic energy of the state it sees."""

    name = "elastic"
    description = ("Durian's harmonic overlap repulsion between touching bubbles, with "
                   "overdamped drag mu0")
    adds_forces = True
    needs_pairs = True

    def add_forces(self, ev: Evaluation, out, drag) -> None:
        r, d, s = ev.geometry()
        ev.energy = scaled_elastic_forces(r, d, s, ev.pi, ev.pj, self.consts.f0, drag, out)
