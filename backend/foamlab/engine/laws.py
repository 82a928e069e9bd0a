"""Pair laws of the bubble model: small scalar functions of one pair, kept apart from the loops
that map them over the pair list (the effects, observables, removal, minimiser, rheology).

- Harmonic overlap repulsion (Durian, PRL 75, 4780 (1995), doi:10.1103/PhysRevLett.75.4780):
  ``U_ij = (F0/2) s (1 - d/s)^2`` for ``d < s = R_i + R_j``, force magnitude ``F0 (1 - d/s)``
  along the centre line.
- Contact "area" of two touching bubbles (Gardiner, Dlugogorski & Jameson, J. Rheol. 44, 1057
  (2000), doi:10.1122/1.551130): ``A_ij = 2h`` (2D chord) or ``pi h^2`` (3D disk),
  ``h^2 = R_i^2 - ((d^2 + R_i^2 - R_j^2)/(2d))^2``, and ``h^2 = min(R_i, R_j)^2`` when one
  centre lies inside the other bubble.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, inline="always")
def overlap(d, s):
    """Relative overlap ``xi = max(1 - d/s, 0)`` of a pair at distance d, contact distance s.

    Branch-free: in the elastic kernel over all listed pairs this measured 1.35x faster than
    skipping the pairs out of contact, whose test is unpredictable.
    """
    return max(1.0 - d / s, 0.0)


@njit(cache=True, inline="always")
def harmonic_force(xi, k):
    """Force magnitude ``k xi`` along the centre line (k = F0 for the physical force)."""
    return k * xi


@njit(cache=True, inline="always")
def harmonic_energy(xi, s, k):
    """Pair energy ``(k/2) s xi^2``."""
    return 0.5 * k * s * xi * xi


@njit(cache=True, inline="always")
def harmonic_overlap(d, s, f0):
    """(force magnitude f, energy U) of one pair at distance d, contact distance s; both 0
    out of contact."""
    xi = overlap(d, s)
    return harmonic_force(xi, f0), harmonic_energy(xi, s, f0)


@njit(cache=True, inline="always")
def contact_area(d, ri, rj, dim):
    """A_ij of two bubbles at centre distance d (0 if they do not touch), docs/model.md §1."""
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


def harmonic_force_and_stiffness(d, s, f0):
    """Harmonic overlap law on arrays: ``(f, k)`` with ``f = f0 (1 - d/s)`` the repulsive force
    magnitude and ``k = -df/dd = f0/s`` the normal stiffness, both 0 where ``d >= s``.

    ``d``, ``s`` [c] centre distances and contact distances ``R_i + R_j`` (box units), ``f0`` the
    force scale; returns two float64 arrays [c]. The same law as :func:`harmonic_overlap`
    (Durian 1995), vectorised for the linear-response assembly (rheology).
    """
    import numpy as np  # needed by this array form only

    d = np.asarray(d, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    touching = d < s
    f = np.where(touching, f0 * (1.0 - d / s), 0.0)
    k = np.where(touching, f0 / s, 0.0)
    return f, k
