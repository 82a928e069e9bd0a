"""Small relaxed Durian packings for tests (brute force, independent of the engine's kernels).

Energy (docs/model.md §1): ``E = sum_{i<j, d<s} (f0/2) s (1 - d/s)^2`` with Lees–Edwards minimum
image.
``relax`` minimises it with L-BFGS on the analytic gradient and then polishes with a few
Newton steps on a finite-difference Hessian (pseudo-inverse: the translations are zero modes),
down to a residual force of about 1e-13 f0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from foamlab.engine.geometry import minimum_image_array


@dataclass(frozen=True)
class Packing:
    """``positions [n, dim]``, ``radii [n]``, ``box [dim]``, ``tilt``, ``f0``."""

    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray
    tilt: float = 0.0
    f0: float = 1.0

    @property
    def dim(self) -> int:
        return self.positions.shape[1]

    @property
    def volume(self) -> float:
        return float(np.prod(self.box))


def energy_and_gradient(x, radii, box, tilt=0.0, f0=1.0):
    """``(E, dE/dx [n, dim])`` of the harmonic-overlap energy by summing over all pairs."""
    n = len(radii)
    ii, jj = np.triu_indices(n, k=1)
    r = minimum_image_array(x[jj] - x[ii], box, tilt)
    d = np.sqrt((r**2).sum(axis=1))
    s = radii[ii] + radii[jj]
    on = d < s
    ii, jj, r, d, s = ii[on], jj[on], r[on], d[on], s[on]
    xi = 1.0 - d / s
    e = float(np.sum(0.5 * f0 * s * xi**2))
    # dU/dr = U'(d) n = -f n with f = f0 xi; r = x_j - x_i.
    g_r = (-(f0 * xi) / d)[:, None] * r
    grad = np.zeros_like(x)
    np.add.at(grad, jj, g_r)
    np.add.at(grad, ii, -g_r)
    return e, grad


def _fd_hessian(x, radii, box, tilt, f0, h=1e-6):
    n, dim = x.shape
    flat = x.ravel()
    hess = np.zeros((n * dim, n * dim))
    for a in range(n * dim):
        xp = flat.copy()
        xm = flat.copy()
        xp[a] += h
        xm[a] -= h
        gp = energy_and_gradient(xp.reshape(n, dim), radii, box, tilt, f0)[1].ravel()
        gm = energy_and_gradient(xm.reshape(n, dim), radii, box, tilt, f0)[1].ravel()
        hess[a] = (gp - gm) / (2 * h)
    return 0.5 * (hess + hess.T)


def relax(x0, radii, box, tilt=0.0, f0=1.0, ftol=1e-13, newton_steps=6):
    """Minimise the energy at fixed box and tilt from ``x0``; returns ``(x, E, max|F|)``."""
    n, dim = x0.shape

    def fun(flat):
        e, g = energy_and_gradient(flat.reshape(n, dim), radii, box, tilt, f0)
        return e, g.ravel()

    res = minimize(
        fun,
        x0.ravel(),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 20000, "maxcor": 30, "ftol": 0.0, "gtol": 1e-14},
    )
    x = res.x.reshape(n, dim)
    for _ in range(newton_steps):
        e, g = energy_and_gradient(x, radii, box, tilt, f0)
        if np.abs(g).max() < ftol:
            break
        hess = _fd_hessian(x, radii, box, tilt, f0)
        step = np.linalg.lstsq(hess, -g.ravel(), rcond=1e-10)[0]
        x = x + step.reshape(n, dim)
    e, g = energy_and_gradient(x, radii, box, tilt, f0)
    return x, e, float(np.abs(g).max())


def random_packing(n, dim, phi, cv=0.2, seed=0, f0=1.0, mean_radius=1.0):
    """Gaussian radii (mean ``mean_radius``, s.d. ``cv`` of it, redrawn below 0.3 of the mean),
    uniform random positions in a cubic box at gas fraction ``phi``, relaxed to a minimum."""
    rng = np.random.default_rng(seed)
    radii = np.empty(0)
    while len(radii) < n:
        r = rng.normal(mean_radius, cv * mean_radius, size=n)
        radii = np.concatenate([radii, r[r > 0.3 * mean_radius]])
    radii = radii[:n]
    cd = math.pi if dim == 2 else 4.0 * math.pi / 3.0
    side = (cd * np.sum(radii**dim) / phi) ** (1.0 / dim)
    box = np.full(dim, side)
    x0 = rng.uniform(0.0, side, size=(n, dim))
    x, _, fmax = relax(x0, radii, box, 0.0, f0)
    if fmax > 1e-11:
        raise RuntimeError(f"packing did not relax: max force {fmax:.2e}")
    return Packing(positions=x, radii=radii, box=box, tilt=0.0, f0=f0)
