"""Elastic effect: Durian's harmonic overlap repulsion with overdamped drag.

Pair law (SPEC §1, Durian PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
``U_ij = (F0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``; force on i along ``-n`` of magnitude
``f = F0 (1 - d/s)``. Overdamped motion: ``mu0 dx_i/dt = sum_j F_ij``.
"""

from __future__ import annotations

import math

from numba import njit

from .base import Effect, Evaluation


@njit(cache=True, inline="always")
def harmonic_overlap(d, s, f0):
    """(force magnitude f, energy U) of one pair at distance d, contact distance s."""
    if d >= s:
        return 0.0, 0.0
    xi = 1.0 - d / s
    return f0 * xi, 0.5 * f0 * s * xi * xi


@njit(cache=True)
def elastic_rates(x, rad, pi, pj, m, box, tilt, f0, mu0, dx):
    """Add ``F_i / mu0`` to dx [n, dim] for every listed pair in contact; return total energy.

    Branch-free over the listed pairs (a pair out of contact contributes exactly 0): measured
    1.35x faster than skipping them, since contact/no-contact is unpredictable.
    Coincident centres (d = 0) are pushed apart along +x (a deterministic choice).
    """
    dim = x.shape[1]
    inv_mu = 1.0 / mu0
    lx = box[0]
    ly = box[1]
    sh = tilt * ly
    energy = 0.0
    if dim == 2:
        for q in range(pi.shape[0]):
            i = pi[q]
            j = pj[q]
            rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
            ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
            s = rad[i] + rad[j]
            d = math.sqrt(rx * rx + ry * ry)
            xi = max(1.0 - d / s, 0.0)
            energy += 0.5 * f0 * s * xi * xi
            if d > 1e-14 * s:
                g = f0 * inv_mu * xi / d
                gx = g * rx
                gy = g * ry
            else:
                gx = f0 * inv_mu * xi
                gy = 0.0
            dx[i, 0] -= gx
            dx[i, 1] -= gy
            dx[j, 0] += gx
            dx[j, 1] += gy
    else:
        lz = box[2]
        for q in range(pi.shape[0]):
            i = pi[q]
            j = pj[q]
            rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
            ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
            rz = x[j, 2] - x[i, 2] + m[q, 2] * lz
            s = rad[i] + rad[j]
            d = math.sqrt(rx * rx + ry * ry + rz * rz)
            xi = max(1.0 - d / s, 0.0)
            energy += 0.5 * f0 * s * xi * xi
            if d > 1e-14 * s:
                g = f0 * inv_mu * xi / d
                gx = g * rx
                gy = g * ry
                gz = g * rz
            else:
                gx = f0 * inv_mu * xi
                gy = 0.0
                gz = 0.0
            dx[i, 0] -= gx
            dx[i, 1] -= gy
            dx[i, 2] -= gz
            dx[j, 0] += gx
            dx[j, 1] += gy
            dx[j, 2] += gz
    return energy


class Elastic(Effect):
    """Harmonic overlap forces; records the elastic energy of the state it sees."""

    name = "elastic"
    moves_positions = True
    needs_pairs = True

    def add_rates(self, ev: Evaluation, dx, dv) -> None:
        c = self.consts
        ev.energy = elastic_rates(
            ev.x, ev.rad, ev.pi, ev.pj, ev.m, ev.box, ev.tilt, c.f0, c.mu0, dx
        )
