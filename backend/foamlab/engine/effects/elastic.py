"""Elastic effect: Durian's harmonic overlap repulsion with overdamped drag.

Pair law (SPEC §1, Durian PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
``U_ij = (F0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``; force on i along ``-n`` of magnitude
``f = F0 (1 - d/s)``. Overdamped motion: ``mu0 dx_i/dt = sum_j F_ij``.
"""

from __future__ import annotations

from numba import njit

from .base import Effect, Evaluation


@njit(cache=True)
def elastic_rates(r, d, s, pi, pj, f0, mu0, dx):
    """Add ``F_i / mu0`` to dx [n, dim] for every listed pair (r_ij [p, dim], d [p],
    s = R_i + R_j [p]); return the total elastic energy.

    Branch-free over the listed pairs (a pair out of contact contributes exactly 0): measured
    1.35x faster than skipping them, since contact/no-contact is unpredictable.
    Coincident centres (d = 0) are pushed apart along +x (a deterministic choice).
    """
    dim = dx.shape[1]
    c = f0 / mu0
    energy = 0.0
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        dq = d[q]
        sq = s[q]
        xi = max(1.0 - dq / sq, 0.0)
        energy += 0.5 * f0 * sq * xi * xi
        if dq > 1e-14 * sq:
            g = c * xi / dq
            # components written out: a loop over dim measured 1.5x slower in 2D
            gx = g * r[q, 0]
            gy = g * r[q, 1]
            dx[i, 0] -= gx
            dx[i, 1] -= gy
            dx[j, 0] += gx
            dx[j, 1] += gy
            if dim == 3:
                gz = g * r[q, 2]
                dx[i, 2] -= gz
                dx[j, 2] += gz
        else:
            dx[i, 0] -= c * xi
            dx[j, 0] += c * xi
    return energy


class Elastic(Effect):
    """Harmonic overlap forces; records the elastic energy of the state it sees."""

    name = "elastic"
    moves_positions = True
    needs_pairs = True

    def add_rates(self, ev: Evaluation, dx, dv) -> None:
        r, d, s = ev.geometry()
        ev.energy = elastic_rates(r, d, s, ev.pi, ev.pj, self.consts.f0, self.consts.mu0, dx)
