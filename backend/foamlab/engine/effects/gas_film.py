"""Gas-film effect: coarsening by gas diffusion through the films between touching bubbles.

Gardiner, Dlugogorski & Jameson, J. Rheol. 44, 1057 (2000), doi:10.1122/1.551130; SPEC §1:
``dV_i/dt = K sum_j A_ij (1/R_j - 1/R_i)`` over touching pairs, with the contact "area"
``A_ij = 2h`` (2D chord) or ``pi h^2`` (3D disk), ``h^2 = R_i^2 - ((d^2 + R_i^2 - R_j^2)/(2d))^2``,
and ``h^2 = min(R_i, R_j)^2`` when one centre lies inside the other bubble.
Each pair's flux is added to one bubble and subtracted from the other, so sum V is conserved.
"""

from __future__ import annotations

import math

from numba import njit

from .base import Effect, Evaluation


@njit(cache=True, inline="always")
def contact_area(d, ri, rj, dim):
    """A_ij of two bubbles at centre distance d (0 if they do not touch), SPEC §1."""
    if d >= ri + rj:
        return 0.0
    if d < max(ri, rj):
        h2 = min(ri, rj) ** 2  # one centre lies inside the other bubble
    else:
        a = (d * d + ri * ri - rj * rj) / (2.0 * d)
        h2 = ri * ri - a * a
        if h2 < 0.0:
            h2 = 0.0
    if dim == 2:
        return 2.0 * math.sqrt(h2)
    return math.pi * h2


@njit(cache=True)
def film_rates(x, rad, pi, pj, m, box, tilt, k_film, dv):
    """Add the film flux of every touching listed pair to dv [n]."""
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    sh = tilt * ly
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        rx = x[j, 0] - x[i, 0] + m[q, 0] * lx + m[q, 1] * sh
        ry = x[j, 1] - x[i, 1] + m[q, 1] * ly
        d2 = rx * rx + ry * ry
        if dim == 3:
            rz = x[j, 2] - x[i, 2] + m[q, 2] * box[2]
            d2 += rz * rz
        ri = rad[i]
        rj = rad[j]
        s = ri + rj
        if d2 >= s * s or ri <= 0.0 or rj <= 0.0:
            continue
        a = contact_area(math.sqrt(d2), ri, rj, dim)
        flux = k_film * a * (1.0 / rj - 1.0 / ri)
        dv[i] += flux
        dv[j] -= flux


class GasFilm(Effect):
    """Pairwise gas exchange through contact films (the paper's coarsening)."""

    name = "gas_film"
    moves_volumes = True
    needs_pairs = True
    exchanges_gas = True

    def add_rates(self, ev: Evaluation, dx, dv) -> None:
        film_rates(ev.x, ev.rad, ev.pi, ev.pj, ev.m, ev.box, ev.tilt, self.consts.k_film, dv)
