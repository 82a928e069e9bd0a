"""Periodic box geometry: volumes and radii, minimum image under Lees–Edwards shear.

Conventions (docs/model.md §1):

- Positions ``x`` have shape ``[n, dim]`` (``dim`` = 2 or 3), Cartesian, box units.
- The box is ``box = [Lx, Ly(, Lz)]`` plus a shear ``tilt`` (dimensionless strain gamma):
  the periodic images of a point are ``x + a*Lx*e_x + b*(Ly*e_y + tilt*Ly*e_x) (+ c*Lz*e_z)``
  (Lees–Edwards with offset ``tilt*Ly``; the gradient direction is y, flow along x).
- ``r_ij = x_j - x_i`` (minimum image), ``d = |r_ij|``.
- A bubble's "volume" is ``pi R^2`` in 2D and ``4/3 pi R^3`` in 3D.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .parallel import MIN_BUBBLES, threaded


def volume_prefactor(dim: int) -> float:
    """c_D in V = c_D R^D: pi (2D) or 4 pi / 3 (3D)."""
    if dim == 2:
        return math.pi
    if dim == 3:
        return 4.0 * math.pi / 3.0
    raise ValueError(f"dim must be 2 or 3, got {dim}")


def volume_of(radii: np.ndarray, dim: int) -> np.ndarray:
    """V_i = c_D R_i^D; shape [n]."""
    return volume_prefactor(dim) * np.asarray(radii, dtype=np.float64) ** dim


def radius_of(volumes: np.ndarray, dim: int) -> np.ndarray:
    """R_i = (V_i / c_D)^(1/D), with non-positive volumes mapped to radius 0; shape [n]."""
    v = np.maximum(np.asarray(volumes, dtype=np.float64), 0.0)
    return (v / volume_prefactor(dim)) ** (1.0 / dim)


@njit(cache=True)
def _radii_range(vol, dim, out, lo, hi):
    if dim == 2:
        c = 1.0 / math.pi
        for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
            v = vol[i]
            out[i] = math.sqrt(v * c) if v > 0.0 else 0.0
    else:
        c = 3.0 / (4.0 * math.pi)
        for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
            v = vol[i]
            out[i] = (v * c) ** (1.0 / 3.0) if v > 0.0 else 0.0


@njit(cache=True)
def _radii_from_volumes(vol, dim, out):
    _radii_range(vol, dim, out, np.int64(0), vol.shape[0])


_RADII_BLOCK = 1 << 15


@njit(parallel=True, cache=True)
def _radii_from_volumes_par(vol, dim, out):
    n = vol.shape[0]
    for b in prange((n + _RADII_BLOCK - 1) // _RADII_BLOCK):
        _radii_range(vol, dim, out, b * _RADII_BLOCK, min(n, (b + 1) * _RADII_BLOCK))


def radii_from_volumes(vol, dim, out):
    """In-place R_i = (max(V_i, 0)/c_D)^(1/D) (threaded for large N: the same values)."""
    if threaded(vol.shape[0], MIN_BUBBLES):
        _radii_from_volumes_par(vol, dim, out)
    else:
        _radii_from_volumes(vol, dim, out)


@njit(cache=True)
def _largest(a):
    return a.max()


SMALL_ARRAY = 256  # below this length a compiled reduction beats numpy's call overhead


def largest(a: np.ndarray) -> float:
    """``float(a.max())`` (NaN if any value is NaN), of a non-empty 1-d float array; small
    arrays (a per-step test on a tiny foam) through a compiled loop, large ones through
    numpy's vectorised one."""
    return float(_largest(a) if a.shape[0] < SMALL_ARRAY else a.max())


def box_volume(box: np.ndarray) -> float:
    """prod(L): the tilt does not change the volume."""
    return float(np.prod(box))


def gas_fraction(radii: np.ndarray, box: np.ndarray) -> float:
    """phi = sum V_i / prod(L) (overlaps counted twice)."""
    dim = len(box)
    return float(volume_of(radii, dim).sum() / box_volume(box))


def minimum_image_array(dr: np.ndarray, box: np.ndarray, tilt: float = 0.0) -> np.ndarray:
    """Vectorised minimum image of separations ``dr`` [m, dim]; returns a new array."""
    dr = np.array(dr, dtype=np.float64, copy=True)
    box = np.asarray(box, dtype=np.float64)
    if dr.shape[1] == 3:
        dr[:, 2] -= box[2] * np.rint(dr[:, 2] / box[2])
    ky = np.rint(dr[:, 1] / box[1])
    dr[:, 1] -= ky * box[1]
    dr[:, 0] -= ky * tilt * box[1]
    dr[:, 0] -= box[0] * np.rint(dr[:, 0] / box[0])
    return dr


@njit(cache=True)
def _wrap_range(x, box, tilt, out, lo, hi):
    """:func:`wrap_positions` of bubbles [lo, hi) into ``out``, one bubble at a time (the
    same operations in the same order as the array form it replaced, so the same bits; one
    pass over memory instead of eight: 3D N = 10^6 took 34 ms). ``np.floor``, not
    ``math.floor``: in compiled code the latter is an integer, which loses the sign of a
    zero."""
    dim = x.shape[1]
    lx = box[0]
    ly = box[1]
    for i in range(np.uint64(lo), np.uint64(hi)):
        if dim == 3:
            z = x[i, 2]
            out[i, 2] = z - box[2] * np.floor(z / box[2])
        y = x[i, 1]
        ky = np.floor(y / ly)
        y = y - ky * ly
        xx = x[i, 0] - ky * tilt * ly
        out[i, 1] = y
        out[i, 0] = xx - lx * np.floor((xx - tilt * y) / lx)


@njit(cache=True)
def _wrap_into(x, box, tilt, out):
    """:func:`wrap_positions` into ``out`` (:func:`_wrap_range` over every bubble)."""
    _wrap_range(x, box, tilt, out, np.int64(0), x.shape[0])


def wrap_positions(x: np.ndarray, box: np.ndarray, tilt: float = 0.0) -> np.ndarray:
    """Map positions into the primary cell, a parallelogram under shear: 0 <= y < Ly,
    0 <= x - tilt*y < Lx (0 <= z < Lz); returns a new array."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty_like(x)
    _wrap_into(x, np.asarray(box, dtype=np.float64), float(tilt), out)
    return out


def brute_force_contacts(
    x: np.ndarray, radii: np.ndarray, box: np.ndarray, tilt: float = 0.0, extra: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i<j with d < R_i + R_j + extra, by the O(N^2) minimum-image definition.

    Returns ``(pairs [m, 2], r_ij [m, dim])``. A reference for tests and tiny systems only.
    """
    n = len(radii)
    ii, jj = np.triu_indices(n, k=1)
    dr = minimum_image_array(x[jj] - x[ii], box, tilt)
    d = np.sqrt((dr**2).sum(axis=1))
    keep = d < radii[ii] + radii[jj] + extra
    return np.stack([ii[keep], jj[keep]], axis=1), dr[keep]
