"""Relaxation to a true local energy minimum at frozen radii and fixed strain, or a report
saying why not (docs/model.md §4, docs/rheology.md "Relaxation to a minimum").

Linear-response G* is only meaningful about a stable minimum of the elastic energy
(Tighe, PRL 107, 158303 (2011), doi:10.1103/PhysRevLett.107.158303): force balance, and a
Hessian that is positive semi-definite on the non-rattler subspace orthogonal to the global
translations. :func:`relax_to_minimum` gets there in three steps:

1. **FIRE** (:func:`foamlab.engine.minimize.fire_relax`) until the largest net force is below
   ``ftol * F0``, or until it stalls close to a minimum (below ``newton_below`` F0, its best
   largest force has not halved in ``stall_steps`` steps).
2. **Newton** (damped, Levenberg–Marquardt, with a trust radius) on the sparse Hessian of
   all bubbles at the current contact network, ``(H + mu I) dx = F``, with a backtracking
   line search on the energy (a round that does not lower the largest force is undone); the
   pair list is re-checked at every trial point, so contacts that open or close are handled,
   and the Hessian is re-assembled from the new contacts at the next step.
3. **Stability**: the smallest eigenvalue ``lambda_min`` of the Hessian of the bubbles that
   touch another (a bubble without contact adds only zero rows), restricted to the orthogonal
   complement of the global translations. All of them, not only the non-rattlers of the G*
   assembly: a bubble squeezed between two others (two contacts, a rattler by the ``dim + 1``
   rule) with a non-zero force is a saddle that K_pp would not see. Its sign is certified by
   the inertia of ``H + s I`` (sparse LU without off-diagonal pivoting = LDL^T: all pivots
   positive <=> every eigenvalue > -s, Sylvester's law), starting at ``s = eig_tol k`` (so one
   factorisation decides "stable") and growing tenfold until it is positive definite; its
   value comes from shift-invert Lanczos (ARPACK) about ``-s``, which then converges to the
   lowest eigenvalues first (dense ``eigh`` below 400 dofs). A saddle
   (``lambda_min < -eig_tol k``) is pushed off along its unstable mode (both signs tried, the
   lower energy kept), relaxed again, and checked again, at most ``max_pushes`` times.

Units: forces in F0 (``max_force``), eigenvalues relative to the typical contact stiffness
``k = F0 / (2 <R>)`` (``<R>`` over the non-rattlers). Deterministic: no random numbers (ARPACK
starts from a fixed vector) and serial BLAS, so the same input gives the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .effects.elastic import elastic_forces
from .laws import harmonic_force_and_stiffness
from .minimize import _max_norm, fire_relax
from .neighbors import PairList

# Saddle threshold on lambda_min / k (a stable minimum relaxed to 1e-10 F0 has eigenvalues
# within ~1e-10 k of its exact Hessian's; floppy modes then read ~1e-13).
EIG_TOL = 1e-8
# Newton gives up after this many steps without halving the largest force.
_NEWTON_PATIENCE = 8
# Largest system (dofs) whose projected Hessian is diagonalised densely.
_DENSE_MAX = 400


@dataclass(frozen=True)
class Stability:
    """``min_eigenvalue`` (lambda_min / k, None if not found), ``stiffness`` k (F0/length),
    ``n_active`` non-rattlers, ``n_rattlers``, ``mode`` [len(active), dim] unit eigenvector of
    lambda_min over the bubbles in contact ``active`` (None if none), ``shifts`` LU
    factorisations used."""

    min_eigenvalue: float | None
    stiffness: float
    n_active: int
    n_rattlers: int
    mode: np.ndarray | None
    active: np.ndarray
    shifts: int


@dataclass(frozen=True)
class RelaxReport:
    """What :func:`relax_to_minimum` reached (module doc for the definitions).

    ``converged``: largest force below ``ftol`` F0 and (when checked) ``min_eigenvalue`` >=
    ``-eig_tol`` or the state is unjammed; ``max_force`` in F0; ``energy`` elastic energy;
    ``min_eigenvalue`` lambda_min/k of the projected Hessian (None when not checked or no
    non-rattler is left); ``stable`` whether it is >= -eig_tol (None when not checked);
    ``fire_steps``, ``newton_steps``, ``pushes``; ``unjammed``: no rigid backbone (no bubble
    left after rattler removal); ``n_rattlers``; ``reason``: why not converged (None if it is).
    """

    converged: bool
    max_force: float
    energy: float
    min_eigenvalue: float | None
    stable: bool | None
    fire_steps: int
    newton_steps: int
    pushes: int
    unjammed: bool
    n_rattlers: int
    reason: str | None

    def to_dict(self) -> dict:
        return {
            "converged": bool(self.converged),
            "max_force": float(self.max_force),
            "energy": float(self.energy),
            "min_eigenvalue": None if self.min_eigenvalue is None else float(self.min_eigenvalue),
            "stable": self.stable,
            "fire_steps": int(self.fire_steps),
            "newton_steps": int(self.newton_steps),
            "pushes": int(self.pushes),
            "unjammed": bool(self.unjammed),
            "reason": self.reason,
        }


class _Energy:
    """Elastic energy, forces and sparse Hessian of all bubbles (the engine's pair law and
    kernels, a pair list with a skin that is re-checked at every evaluation)."""

    def __init__(self, rad, box, f0, tilt):
        self.rad = np.asarray(rad, dtype=np.float64)
        self.box = np.asarray(box, dtype=np.float64)
        self.f0, self.tilt = float(f0), float(tilt)
        self.pl = PairList(0.3 * float(self.rad.mean()))

    def __call__(self, x):
        """``(energy, forces [n, dim], max force / f0)``; ``x`` may be wrapped in place."""
        self.pl.ensure(x, self.rad, self.box, self.tilt, wrap=True)
        r, d, s = self.pl.geometry(x, self.rad, self.box, self.tilt)
        f = np.zeros_like(x)
        e = elastic_forces(r, d, s, self.pl.pi, self.pl.pj, self.f0, f)
        return e, f, _max_norm(f) / self.f0

    def hessian(self, x):
        """Sparse Hessian [n dim, n dim] of the energy at ``x`` (touching pairs only)."""
        self.pl.ensure(x, self.rad, self.box, self.tilt, wrap=True)
        r, d, s = self.pl.geometry(x, self.rad, self.box, self.tilt)
        on = d < s
        return _pair_hessian(x.shape[0], x.shape[1], self.pl.pi[on], self.pl.pj[on],
                             r[on], d[on], s[on], self.f0)


def _pair_hessian(n, dim, i, j, r, d, s, f0):
    f, k = harmonic_force_and_stiffness(d, s, f0)
    nv = r / d[:, None]
    t = f / d
    blk = (k + t)[:, None, None] * nv[:, :, None] * nv[:, None, :] \
        - t[:, None, None] * np.eye(dim)[None]
    a = np.arange(dim)
    ri = (np.asarray(i, np.int64)[:, None] * dim + a)[:, :, None]
    rj = (np.asarray(j, np.int64)[:, None] * dim + a)[:, :, None]
    ci, cj = np.swapaxes(ri, 1, 2), np.swapaxes(rj, 1, 2)
    shp = blk.shape
    rows = np.concatenate([np.broadcast_to(q, shp).ravel() for q in (ri, rj, ri, rj)])
    cols = np.concatenate([np.broadcast_to(q, shp).ravel() for q in (ci, cj, cj, ci)])
    vals = np.concatenate([blk.ravel(), blk.ravel(), -blk.ravel(), -blk.ravel()])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n * dim, n * dim))


def newton_relax(x, rad, box, f0, *, ftol=1e-10, tilt=0.0, max_steps=60, energy=None):
    """Damped Newton steps (module doc, step 2) on ``x`` in place until the largest force is
    below ``ftol * f0``; returns ``(steps, max_force / f0, energy)``.

    Each step solves ``(H + mu k I) dx = F`` (``mu`` grows tenfold while the step is not a
    descent direction), caps the largest bubble displacement at a trust radius (from
    ``0.01 <R>``: doubled after a full step, quartered after a failed line search) and
    backtracks on the energy (Armijo; at round-off level a lower largest force is accepted).
    Stops early when no step is accepted, or when 8 steps in a row have not halved the
    largest force (the state is not in Newton's basin yet)."""
    ev = energy if energy is not None else _Energy(rad, box, f0, tilt)
    e, f, fmax = ev(x)
    mean_r = float(np.mean(rad))
    kbar = float(f0) / (2.0 * mean_r)
    trust = 0.01 * mean_r
    mu = 1e-10
    steps = since = 0
    best = fmax
    while steps < max_steps and fmax >= ftol:
        h = ev.hessian(x)
        eye = sp.identity(h.shape[0], format="csc")
        fr = f.ravel()
        accepted = False
        while mu <= 1e2 and not accepted:
            try:
                lu = spla.splu((h + (mu * kbar) * eye).tocsc(), permc_spec="MMD_AT_PLUS_A")
                dx = lu.solve(fr)
            except RuntimeError:
                dx = None
            if dx is None or not np.all(np.isfinite(dx)) or fr @ dx <= 0.0:
                mu *= 10.0
                continue
            dx = dx.reshape(x.shape)
            big = float(np.sqrt((dx**2).sum(axis=1)).max())
            capped = big > trust
            if capped:
                dx *= trust / big
            slope = float(fr @ dx.ravel())
            t = 1.0
            for _ in range(8):
                trial = x + t * dx
                e1, f1, fmax1 = ev(trial)
                if (e1 <= e - 1e-4 * t * slope
                        or (e1 <= e + 1e-12 * abs(e) and fmax1 < fmax)):
                    accepted = True
                    break
                t *= 0.5
            if accepted:
                if t == 1.0:
                    trust = max(trust, 2.0 * min(big, trust))
                else:
                    trust *= 0.5
            else:
                trust *= 0.25
                if trust < 1e-12 * mean_r:
                    mu *= 10.0
                    trust = 1e-3 * mean_r
        steps += 1
        if not accepted:
            break
        x[:] = trial
        e, f, fmax = e1, f1, fmax1
        mu = max(mu * 0.1, 1e-12)
        if fmax < 0.5 * best:
            best, since = fmax, 0
        else:
            since += 1
            if since >= _NEWTON_PATIENCE:  # not in Newton's basin: leave it to FIRE
                break
    return steps, float(fmax), float(e)


def _translations(n_act, dim):
    t = np.zeros((n_act * dim, dim))
    for a in range(dim):
        t[a::dim, a] = 1.0 / math.sqrt(n_act)
    return t


def _positive_definite(lu) -> bool:
    """All pivots positive and no off-diagonal pivoting: an LDL^T of a PD matrix."""
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return False
    return bool(np.all(lu.U.diagonal() > 0.0))


def projected_min_eigenvalue(h, dim, stiffness, eig_tol=EIG_TOL):
    """``(lambda_min / k, unit eigenvector [m], factorisations)`` of ``h`` restricted to the
    orthogonal complement of the global translations (module doc, step 3).

    ``h + s I`` is factorised for ``s = eig_tol k, 10 s, ...`` until it is positive definite
    (at the first try exactly when ``lambda_min >= -eig_tol k``); shift-invert Lanczos about
    ``-s`` then finds the lowest eigenvalues first. Dense below ``_DENSE_MAX`` dofs."""
    m = h.shape[0]
    n_act = m // dim
    if m <= dim:
        return None, None, 0
    tr = _translations(n_act, dim)
    if m <= _DENSE_MAX:
        a = h.toarray() + stiffness * (tr @ tr.T)  # translations moved to eigenvalue k
        w, v = np.linalg.eigh(a)
        return float(w[0] / stiffness), v[:, 0], 0
    h = h.tocsc()
    eye = sp.identity(m, format="csc")
    shift, lu, tries = eig_tol * stiffness, None, 0
    opts = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.0,
            "options": {"SymmetricMode": True}}
    while shift <= 100.0 * stiffness:
        tries += 1
        try:
            lu = spla.splu((h + shift * eye).tocsc(), **opts)
            if _positive_definite(lu):
                break
        except RuntimeError:
            pass
        shift *= 10.0
        lu = None
    if lu is None:
        return None, None, tries

    def proj(b):
        return b - tr @ (tr.T @ b)

    def op_inv(b):  # (h + k T T^T + s I)^-1 b
        return proj(lu.solve(proj(b))) + tr @ (tr.T @ b) / (shift + stiffness)

    def op(v):
        return h @ v + stiffness * (tr @ (tr.T @ v))

    a = spla.LinearOperator((m, m), matvec=op, dtype=np.float64)
    oinv = spla.LinearOperator((m, m), matvec=op_inv, dtype=np.float64)
    v0 = proj(np.cos(np.arange(m, dtype=np.float64) * 0.7 + 0.3))
    k = min(3, m - 2)
    try:
        w, v = spla.eigsh(a, k=k, sigma=-shift, which="LM", OPinv=oinv, v0=v0,
                          ncv=min(m - 1, 32), tol=1e-10, maxiter=3000)
    except spla.ArpackNoConvergence as exc:
        w, v = exc.eigenvalues, exc.eigenvectors
        if len(w) == 0:
            return None, None, tries
    j = int(np.argmin(w))
    return float(w[j] / stiffness), v[:, j], tries


def stability(x, rad, box, f0, tilt=0.0, energy=None, eig_tol=EIG_TOL) -> Stability:
    """Smallest eigenvalue of the Hessian of the bubbles in contact, projected off the global
    translations (module doc, step 3); the rattler analysis gives ``n_active``."""
    from .observables import rattler_analysis
    from .rheology.blas import serial_blas

    rad = np.asarray(rad, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, dim = x.shape
    ev = energy if energy is not None else _Energy(rad, box, f0, tilt)
    ev.pl.ensure(x, rad, ev.box, ev.tilt, wrap=False)
    r, d, s = ev.pl.geometry(x, rad, ev.box, ev.tilt)
    on = d < s
    pi, pj = ev.pl.pi[on].astype(np.int64), ev.pl.pj[on].astype(np.int64)
    keep, _, _ = rattler_analysis(n, pi, pj, dim)
    n_active = int(keep.sum())
    touching = np.zeros(n, dtype=bool)
    touching[pi] = True
    touching[pj] = True
    sel = np.flatnonzero(touching)
    ref = rad[keep] if n_active else rad[sel] if len(sel) else rad
    stiff = float(f0) / (2.0 * float(ref.mean()))
    if len(sel) < 2:
        return Stability(None, stiff, n_active, n - n_active, None, sel, 0)
    h = _pair_hessian(n, dim, pi, pj, r[on], d[on], s[on], f0)
    dofs = (sel[:, None] * dim + np.arange(dim)).ravel()
    h = h[dofs][:, dofs]
    with serial_blas():
        lam, vec, tries = projected_min_eigenvalue(h, dim, stiff, eig_tol)
    mode = None if vec is None else vec.reshape(len(sel), dim) / np.linalg.norm(vec)
    return Stability(lam, stiff, n_active, n - n_active, mode, sel, tries)


def _push(x, ev: _Energy, stab: Stability, amplitude):
    """Move ``x`` along the unstable mode by ``amplitude`` (largest bubble displacement), the
    sign with the lower energy (the + sign on a tie)."""
    dx = np.zeros_like(x)
    dx[stab.active] = stab.mode / np.abs(stab.mode).max() * amplitude
    best = None
    for sign in (1.0, -1.0):
        trial = x + sign * dx
        e, _, _ = ev(trial)
        if best is None or e < best[0]:
            best = (e, trial)
    x[:] = best[1]


def relax_to_minimum(x, rad, box, f0, *, ftol=1e-10, tilt=0.0, max_steps=200_000,
                     stall_steps=10_000, newton_below=1e-5, newton_steps=60,
                     check_stability=True, max_pushes=4, eig_tol=EIG_TOL) -> RelaxReport:
    """Relax ``x`` [n, dim] in place to a local energy minimum at frozen radii ``rad`` and fixed
    box/tilt (module doc); returns a :class:`RelaxReport`.

    ``ftol`` force target (F0); ``max_steps`` FIRE steps in all; ``stall_steps`` FIRE's stall
    window, counted once the largest force is below ``newton_below`` F0 (far from a minimum
    FIRE keeps going: Newton steps there are small and many); ``newton_steps`` Newton steps
    per round (kept only if it lowers the largest force); ``check_stability`` computes the
    projected Hessian's smallest eigenvalue and pushes off saddles (at most ``max_pushes``
    times);
    ``eig_tol``: saddle when ``lambda_min < -eig_tol k``. With ``max_steps=0`` and
    ``newton_steps=0`` nothing moves: the report describes ``x`` as given.
    """
    rad = np.asarray(rad, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    ev = _Energy(rad, box, f0, tilt)
    fire_total = newton_total = pushes = 0
    stab = None
    amplitude = 1e-3 * float(rad.mean())
    fmax, energy = math.inf, 0.0
    while True:
        for rnd in range(2):  # FIRE until stalled, Newton; then FIRE to the budget, Newton
            budget = max_steps - fire_total
            if budget > 0:
                s, fmax, energy = fire_relax(
                    x, rad, box, f0, ftol=ftol, tilt=tilt, max_steps=budget,
                    stall_steps=stall_steps if rnd == 0 else None, stall_below=newton_below)
                fire_total += s
            if fmax < ftol or newton_steps <= 0:
                if fmax >= ftol and budget > 0 and rnd == 0:
                    continue
                break
            before = x.copy()
            s, fmax_n, energy_n = newton_relax(x, rad, box, f0, ftol=ftol, tilt=tilt,
                                               max_steps=newton_steps, energy=ev)
            newton_total += s
            if fmax_n < fmax:
                fmax, energy = fmax_n, energy_n
            else:  # Newton did not help here: back to where FIRE left it
                x[:] = before
            if fmax < ftol or budget <= 0:
                break
        if not check_stability:
            stab = None
            break
        stab = stability(x, rad, box, f0, tilt, energy=ev, eig_tol=eig_tol)
        saddle = (stab.min_eigenvalue is not None and stab.min_eigenvalue < -eig_tol
                  and stab.mode is not None)
        if not saddle or pushes >= max_pushes:
            break
        _push(x, ev, stab, amplitude)
        pushes += 1
        amplitude *= 3.0
    energy, _, fmax = ev(x)  # of the positions returned, whichever step left them
    forces_ok = fmax < ftol
    unjammed = stab is not None and stab.n_active == 0
    lam = None if stab is None else stab.min_eigenvalue
    stable = None
    if stab is not None:
        stable = True if unjammed else (lam is not None and lam >= -eig_tol)
    reasons = []
    if not forces_ok:
        reasons.append(f"largest force {fmax:.3g} F0 above the {ftol:.3g} F0 target after "
                       f"{fire_total} FIRE and {newton_total} Newton steps")
    if stab is not None and not unjammed:
        if lam is None:
            reasons.append("smallest Hessian eigenvalue not found")
        elif lam < -eig_tol:
            reasons.append(f"saddle: smallest projected Hessian eigenvalue {lam:.3g} k "
                           f"after {pushes} pushes")
    return RelaxReport(
        converged=not reasons, max_force=float(fmax), energy=float(energy), min_eigenvalue=lam,
        stable=stable, fire_steps=fire_total, newton_steps=newton_total, pushes=pushes,
        unjammed=unjammed, n_rattlers=0 if stab is None else stab.n_rattlers,
        reason="; ".join(reasons) or None)
