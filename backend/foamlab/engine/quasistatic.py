"""Quasistatic coarsening: the epsilon -> 0 limit of a gas stage (docs/engine.md, docs/model.md §3).

In the limit of slow gas exchange the bubbles sit at mechanical equilibrium at every instant:
positions are slaved to the radii, ``x = x*(V)`` (a local minimum of the elastic energy at
frozen radii, the one reached continuously from the previous state), and only the volumes
evolve, ``dV/dt = f_V(x*(V), V)``, with the film fluxes evaluated at that equilibrium.

:class:`Quasistatic` integrates that ODE with the same adaptive second-order scheme as
:class:`~foamlab.engine.integrators.PC2` (AB2 predictor, trapezoidal corrector, error
``max |R_p - R_c|`` in units of ``<R_in>``, step factor ``0.9 (tol/err)^(1/3)`` in [0.2, 2]);
each stage of the step re-equilibrates the positions (:class:`Equilibrium`: FIRE, warm
started from the previous equilibrium) before the fluxes are evaluated:

1. predict ``V_p`` (AB2), equilibrate ``x_p`` at ``R(V_p)`` starting from ``x_n``, evaluate
   ``f_p = f_V(x_p, V_p)``;
2. correct ``V_c = V_n + h/2 (f_n + f_p)``, equilibrate ``x_c`` at ``R(V_c)`` starting from
   ``x_p``; the error is ``max |R(V_p) - R(V_c)| / <R_in>``;
3. accept ``(x_c, V_c)`` (its rates ``f_n+1`` evaluated at that equilibrium) or reject and shrink.

What makes the right-hand side non-smooth is handled by step control:

- contacts opening and closing make ``f_V`` non-smooth in V: the embedded error estimate sees
  the kink and shrinks the step over it (as for any adaptive step over a discontinuity);
- a rearrangement (the minimum the foam sits in disappears: an avalanche) moves bubbles far
  in one equilibration. A step whose equilibrium moves any bubble by more than ``jump``
  ``<R_in>`` is rejected and shrunk (factor 1/4) until it is shorter than ``dt_star_event``
  (t*): the avalanche is then taken, located in t* to within that resolution;
- an equilibration that does not reach ``ftol`` within ``max_relax_steps`` FIRE steps rejects
  the step (shrunk by 1/4);
- removals: a step that takes a bubble below the removal volume is landed on the crossing
  exactly as pc2 does (the trapezoid's quadratic in V); after the removal the state is
  re-equilibrated at once (:meth:`Quasistatic.settle`), so every state a run reports in such
  a stage is at equilibrium.

The clock: a quasistatic stage advances ``t`` by ``dt*/epsilon`` (the scene's
``physics.epsilon``), so ``t* = epsilon (t - t_gas)`` keeps holding; ``t`` is then the
mechanical time an explicit run at that epsilon would have reached, not time that elapsed in
the mechanics (which is infinitely fast here).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

from .dynamics import StageDynamics
from .effects.elastic import elastic_forces
from .errors import StateOutOfRange, StepSizeFloor
from .geometry import radii_from_volumes, volume_prefactor
from .integrators import Integrator, _first_crossing, ab2_predict, trapezoid_correct_volumes
from .minimize import _fire_mix, _max_norm
from .neighbors import PairList, max_shift, pair_geometry
from .state import State

#: the effects a quasistatic stage may list: elastic forces (relaxed to equilibrium) and gas
#: exchange (integrated in t*); at least one gas effect
QUASISTATIC_EFFECTS = frozenset({"elastic", "gas_film", "gas_bulk"})
QUASISTATIC_GAS = frozenset({"gas_film", "gas_bulk"})


def quasistatic_refusal(effects) -> str | None:
    """Why a stage with these effects cannot run quasistatically, or None if it can."""
    other = [e for e in effects if e not in QUASISTATIC_EFFECTS]
    if other:
        return (f"the stage lists {', '.join(other)}, which drive the foam in mechanical time "
                "and keep their explicit meaning; quasistatic accepts only elastic with "
                "gas_film and/or gas_bulk")
    if not any(e in QUASISTATIC_GAS for e in effects):
        return ("the stage exchanges no gas, so there is no coarsening age to advance; "
                "quasistatic needs gas_film or gas_bulk (with or without elastic)")
    return None


@njit(cache=True)
def _fire_burst(x, v, f, rad, pi, pj, m, box, tilt, f0, ftol, st, x_ref, rad_ref, budget,
                max_steps, r, d, s):
    """FIRE iterations at frozen radii (Bitzek et al. 2006; the constants of
    :func:`foamlab.engine.minimize.fire_relax`) until the largest net force is below
    ``ftol * f0`` (returns 1), ``max_steps`` in all (0), or a bubble moved half the pair
    list's budget from its build position (2: rebuild and call again).

    ``st`` = [dt, dt_max, alpha, n_pos, steps, fmax, energy] is read and written back."""
    dt = st[0]
    dt_max = st[1]
    alpha = st[2]
    n_pos = int(st[3])
    steps = int(st[4])
    fmax = math.inf
    energy = 0.0
    status = 0
    while True:
        pair_geometry(x, rad, pi, pj, m, box, tilt, r, d, s)
        f[:] = 0.0
        energy = elastic_forces(r, d, s, pi, pj, f0, f)
        fmax = _max_norm(f) / f0
        if fmax < ftol:
            status = 1
            break
        if steps >= max_steps:
            break
        if _fire_mix(v, f, alpha) > 0.0:
            n_pos += 1
            if n_pos > 5:
                dt = min(dt * 1.1, dt_max)
                alpha *= 0.99
        else:
            v[:] = 0.0
            dt *= 0.5
            alpha = 0.1
            n_pos = 0
        vf = v.reshape(-1)
        ff = f.reshape(-1)
        xf = x.reshape(-1)
        for k in range(vf.shape[0]):
            vf[k] += dt * ff[k]
            xf[k] += dt * vf[k]
        steps += 1
        if 2.0 * max_shift(x, x_ref, rad, rad_ref) >= budget:
            status = 2
            break
    st[0] = dt
    st[1] = dt_max
    st[2] = alpha
    st[3] = n_pos
    st[4] = steps
    st[5] = fmax
    st[6] = energy
    return status


@njit(cache=True)
def _hessian_coo(r, d, s, pi, pj, f0, rows, cols, vals):
    """COO entries of the Hessian of the harmonic elastic energy over touching listed pairs
    (pair law of docs/model.md §1: ``U = F0 (s - d)^2 / (2 s)``, so ``U'' = F0/s`` along the
    normal and ``U'/d = -F0 (s - d) / (s d)`` across it); returns the count written."""
    dim = r.shape[1]
    c = 0
    for q in range(pi.shape[0]):
        dq = d[q]
        sq = s[q]
        if dq >= sq or dq <= 1e-14 * sq:
            continue
        k = f0 / sq
        t = -k * (sq - dq) / dq
        i = pi[q]
        j = pj[q]
        for a in range(dim):
            na = r[q, a] / dq
            for b in range(dim):
                nb = r[q, b] / dq
                val = k * na * nb + t * ((1.0 if a == b else 0.0) - na * nb)
                ia = i * dim + a
                ja = j * dim + a
                ib = i * dim + b
                jb = j * dim + b
                rows[c] = ia
                cols[c] = ib
                vals[c] = val
                rows[c + 1] = ja
                cols[c + 1] = jb
                vals[c + 1] = val
                rows[c + 2] = ia
                cols[c + 2] = jb
                vals[c + 2] = -val
                rows[c + 3] = ja
                cols[c + 3] = ib
                vals[c + 3] = -val
                c += 4
    return c


class Equilibrium:
    """Mechanical equilibrium at frozen radii on the run's shared pair list: FIRE warm-started
    from the positions given (relaxed in place, not wrapped), to ``max |F_i| < ftol F0``.

    FIRE's time unit is ``sqrt(m / sigma0)`` with unit mass (contact stiffness ~ sigma0/2), so
    ``dt_max = 1`` sits below the stability limit whatever sigma0 is."""

    def __init__(self, pairs: PairList, f0: float, r_in: float, *, ftol: float,
                 max_steps: int, newton_steps: int = 8, dt: float = 0.1,
                 dt_max: float = 1.0):
        self.pairs = pairs
        self.f0 = float(f0)
        self.ftol = float(ftol)
        self.max_steps = int(max_steps)
        unit = 1.0 / math.sqrt(self.f0 / r_in)  # sqrt(m / sigma0)
        self.dt0 = dt * unit
        self.dt_max = dt_max * unit
        self.total_steps = 0  # FIRE steps over the run (statistics)
        self.calls = 0
        self.newton_steps = int(newton_steps)
        self.newton_total = 0  # Newton iterations taken over the run
        self.reg = 1e-9 * self.f0 / r_in  # 1e-9 sigma0
        self.newton_cap = 0.1 * r_in  # Newton steps are scaled to move no bubble further
        self._lu = None  # the kept factorisation of the Hessian, and its matrix
        self._h = None
        self.factorizations = 0
        self.rounds = 20  # Newton rounds, FIRE in between (then FIRE to the end)
        self.fire_round = 300  # FIRE steps at most between two Newton rounds

    def _forces(self, x, rad, box, tilt, f):
        pl = self.pairs
        pl.ensure(x, rad, box, tilt)
        r, d, s = pl.geometry(x, rad, box, tilt)
        f[:] = 0.0
        energy = elastic_forces(r, d, s, pl.pi, pl.pj, self.f0, f)
        return _max_norm(f) / self.f0, energy, (r, d, s)

    def _factor(self, x, rad, box, tilt, r, d, s) -> bool:
        """Factor the Hessian at ``x`` (kept for later equilibrations); False if singular."""
        n, dim = x.shape
        pl = self.pairs
        cap = 4 * dim * dim * pl.n_pairs
        rows = np.empty(cap, np.int64)
        cols = np.empty(cap, np.int64)
        vals = np.empty(cap)
        c = _hessian_coo(r, d, s, pl.pi, pl.pj, self.f0, rows, cols, vals)
        h = sp.csc_matrix((vals[:c], (rows[:c], cols[:c])), shape=(n * dim, n * dim))
        h = (h + sp.identity(n * dim, format="csc") * self.reg).tocsc()
        return self._set_factor(h)

    def _set_factor(self, h) -> bool:
        try:
            self._lu = spla.splu(h, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                 options={"SymmetricMode": True})
        except RuntimeError:  # singular factor
            self._lu, self._h = None, None
            return False
        self._h = h
        self.factorizations += 1
        return True

    def _newton(self, x, rad, box, tilt) -> tuple[bool, float, float]:
        """Newton iterations on the sparse Hessian (regularised by ``1e-9 sigma0`` for rattlers
        and zero modes), each step scaled to move no bubble more than ``newton_cap`` and
        halved (up to 12 times) until it passes an Armijo test on the energy; returns
        ``(converged, max force / F0, energy)`` with ``x`` at the best iterate.

        The factorisation is kept and reused by later equilibrations (the Hessian changes
        little from one step to the next: a chord iteration), and refactored at the current
        point when the kept one fails to give a descent step or to divide the largest force
        by 3."""
        n, dim = x.shape
        f = np.zeros_like(x)
        fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
        x_old = np.empty_like(x)
        fresh = False
        for _ in range(self.newton_steps):
            if fmax < self.ftol:
                return True, fmax, energy
            if self._lu is None or self._h.shape[0] != n * dim:
                if not self._factor(x, rad, box, tilt, r, d, s):
                    break
                fresh = True
            dx = self._lu.solve(f.reshape(-1)).reshape(n, dim)
            big = float(np.abs(dx).max()) if dx.size else 0.0
            slope = float(np.vdot(dx, f))  # -dE/dalpha at alpha = 0
            if not (math.isfinite(big) and slope > 0.0):
                if fresh:
                    break  # not a descent direction (negative curvature): leave it to FIRE
                self._lu = None  # the kept factor is stale: refactor here
                continue
            alpha = min(1.0, self.newton_cap / big) if big > 0.0 else 1.0
            x_old[:] = x
            self.newton_total += 1
            e_ok = energy + 1e-13 * abs(energy)
            for _ in range(12 if fresh else 1):
                x[:] = x_old + alpha * dx
                fmax_new, energy_new, (r, d, s) = self._forces(x, rad, box, tilt, f)
                # Armijo on the energy, or (where energy differences are round-off) a lower
                # largest force at no higher energy
                if energy_new <= energy - 1e-4 * alpha * slope or (
                        fmax_new < fmax and energy_new <= e_ok):
                    break
                alpha *= 0.5
            else:
                x[:] = x_old
                fmax, energy, (r, d, s) = self._forces(x, rad, box, tilt, f)
                if fresh:
                    break
                self._lu = None
                continue
            if not fresh and not fmax_new < fmax / 3.0:
                self._lu = None  # slow chord convergence: refactor at the next iteration
            fmax, energy = fmax_new, energy_new
        return fmax < self.ftol, fmax, energy

    def state_dict(self) -> dict:
        """The kept factorisation's matrix (refactored on load: splu is deterministic)."""
        if self._lu is None:
            return {}
        h = self._h
        return {"eq_h_data": h.data, "eq_h_indices": h.indices, "eq_h_indptr": h.indptr,
                "eq_h_shape": np.array(h.shape), "eq_counts": np.array(
                    [self.factorizations])}

    def load_state_dict(self, d: dict) -> None:
        self._lu = self._h = None
        if "eq_h_data" in d:
            shape = tuple(int(v) for v in d["eq_h_shape"])
            h = sp.csc_matrix((np.array(d["eq_h_data"]), np.array(d["eq_h_indices"]),
                               np.array(d["eq_h_indptr"])), shape=shape)
            self._set_factor(h)
            self.factorizations = int(d["eq_counts"][0])

    def relax(self, x, rad, box, tilt) -> tuple[bool, int, float, float]:
        """Relax ``x`` in place; returns ``(converged, FIRE steps, max force / F0, energy)``.
        Rounds of Newton (:meth:`_newton`) and ``fire_round`` FIRE steps alternate until
        ``ftol`` is met or ``max_steps`` FIRE steps are spent. Raises
        :class:`StateOutOfRange` if the positions leave what the pair list holds."""
        pl = self.pairs
        box = np.asarray(box, dtype=np.float64)
        self.calls += 1
        v = np.zeros_like(x)
        f = np.zeros_like(x)
        steps = 0
        fmax, energy = math.inf, 0.0
        rounds = self.rounds if self.newton_steps else 1
        for rnd in range(rounds):
            if self.newton_steps:
                ok, fmax, energy = self._newton(x, rad, box, tilt)
                if ok:
                    self.total_steps += steps
                    return True, steps, fmax, energy
            # FIRE: the whole way, or (before another Newton round) for fire_round steps
            # at most, or to 1e-2 of where Newton stopped
            last = rnd == rounds - 1
            ftol = self.ftol if last else max(self.ftol, 1e-2 * fmax)
            limit = self.max_steps if last else min(self.max_steps, steps + self.fire_round)
            v[:] = 0.0
            st = np.array([self.dt0, self.dt_max, 0.1, 0.0, float(steps), math.inf, 0.0])
            while True:
                pl.ensure(x, rad, box, tilt)
                if not (np.array_equal(box, pl._box_ref) and tilt == pl._tilt_ref):
                    pl.build(x, rad, box, tilt)  # the burst's test assumes the build's box
                r, d, s = pl.geometry(x, rad, box, tilt)
                status = _fire_burst(x, v, f, rad, pl.pi, pl.pj, pl.m, box, float(tilt),
                                     self.f0, ftol, st, pl._x_ref, pl._rad_ref, pl.skin,
                                     limit, r, d, s)
                if status != 2:
                    break
            steps = int(st[4])
            fmax, energy = float(st[5]), float(st[6])
            if (status == 1 and fmax < self.ftol) or steps >= self.max_steps:
                break
        self.total_steps += steps
        return fmax < self.ftol, steps, fmax, energy


class Quasistatic(Integrator):
    """Adaptive AB2/trapezoid integration of the volumes with the positions held at
    mechanical equilibrium (module docstring). Steps in mechanical time ``h = dt*/epsilon``."""

    method = "quasistatic"

    def __init__(self, r_in: float, *, pairs: PairList, f0: float, epsilon: float, cfg):
        super().__init__(r_in)
        eps = float(epsilon)
        self.eps = eps
        self.tol = float(cfg.tol)
        self.h = float(cfg.dt_star_initial) / eps
        self.h_prev = 0.0
        self.dt_min = float(cfg.dt_star_min) / eps
        self.dt_max = float(cfg.dt_star_max) / eps
        self.h_event = float(cfg.dt_star_event) / eps
        self.jump = float(cfg.jump) * r_in
        self.avalanche = int(cfg.avalanche_steps)
        self._fire_used = 0
        self.ftol = float(cfg.ftol)
        self.f0 = float(f0)
        self.eq = Equilibrium(pairs, f0, r_in, ftol=cfg.ftol, max_steps=cfg.max_relax_steps,
                              newton_steps=cfg.newton_steps)
        self.fv_prev = None
        self.fmax = 0.0  # largest net force / F0 of the current state
        self.events = 0  # accepted steps that took a rearrangement (a jump beyond `jump`)

    # -- history -----------------------------------------------------------------------
    def reset(self) -> None:
        super().reset()
        self.fv_prev = None

    def _reorder_history(self, perm: np.ndarray | None) -> None:
        if perm is None:
            self.fv_prev = None
        elif self.fv_prev is not None:
            self.fv_prev = self.fv_prev[perm]

    def _prepare(self, state: State) -> None:
        self._xp = np.empty_like(state.x)
        self._vp = np.empty_like(state.vol)
        self._rp = np.empty_like(state.rad)
        self._fxp = np.zeros_like(state.x)
        self._fvp = np.zeros_like(state.vol)
        self._xc = np.empty_like(state.x)
        self._vc = np.empty_like(state.vol)
        self._rc = np.empty_like(state.rad)

    # -- equilibrium ---------------------------------------------------------------------
    def _equilibrate(self, dyn: StageDynamics, x, rad, box, tilt) -> bool:
        if not dyn.moves_positions:
            return True
        ok, steps, _, _ = self.eq.relax(x, rad, box, tilt)
        self._fire_used += steps
        return ok

    def _ensure_current(self, dyn: StageDynamics, state: State) -> None:
        """At the start of a history (stage start, after a removal): equilibrate the current
        state at its radii, then its rates."""
        if self.fx is not None and self.fx.shape == state.x.shape:
            return
        self.reset()
        self.fx = np.zeros_like(state.x)
        self.fv = np.zeros_like(state.vol)
        self._prepare(state)
        if dyn.moves_positions:
            ok, steps, fmax, _ = self.eq.relax(state.x, state.rad, state.box, state.tilt)
            if not ok:
                raise StepSizeFloor(
                    f"quasistatic: the state at t*-clock t={state.t:.6g} did not reach "
                    f"equilibrium (largest force {fmax:.3g} F0 > ftol "
                    f"{self.ftol:g}) within integrator.quasistatic.max_relax_steps = "
                    f"{self.eq.max_steps}; raise it or loosen integrator.quasistatic.ftol")
        self._refresh(dyn, state)

    def settle(self, dyn: StageDynamics, state: State) -> None:
        """After a removal: forget the history and re-equilibrate now."""
        self.reset()
        self._ensure_current(dyn, state)

    def _refresh(self, dyn: StageDynamics, state: State) -> None:
        super()._refresh(dyn, state)
        self.fmax = _max_norm(self.fx) * dyn.mu0 / self.f0 if dyn.moves_positions else 0.0

    # -- a step --------------------------------------------------------------------------
    def _attempt(self, dyn: StageDynamics, state: State, h: float) -> tuple[float, str]:
        """Predict, equilibrate, correct, equilibrate a step of size ``h`` into the work
        arrays; returns ``(error in <R_in>, why)``; ``why`` is "" or what failed
        ("negative", "relax", "jump")."""
        vol, x = state.vol, state.x
        xp, vp, rp, xc, vc, rc = self._xp, self._vp, self._rp, self._xc, self._vc, self._rc
        if self.fv_prev is not None:
            r = h / self.h_prev
            a, b = 1.0 + 0.5 * r, -0.5 * r
            fvo = self.fv_prev
        else:
            a, b, fvo = 1.0, 0.0, self.fv
        ab2_predict(vol, self.fv, fvo, h * a, h * b, vp)
        if vp.size and not float(vp.min()) >= 0.0:
            return math.inf, "negative"
        radii_from_volumes(vp, state.dim, rp)
        xp[:] = x
        self._fire_used = 0
        try:
            if not self._equilibrate(dyn, xp, rp, state.box, state.tilt):
                return math.inf, "relax"
            dyn.evaluate(state.t + h, xp, rp, state.box, state.tilt, self._fxp, self._fvp)
        except StateOutOfRange:
            return math.inf, "relax"
        if self._fire_used > self.avalanche and h > self.h_event:
            return math.inf, "jump"  # the predictor already followed an avalanche
        vmin, err = trapezoid_correct_volumes(vol, self.fv, self._fvp, 0.5 * h, rp, vc, rc,
                                              state.dim)
        if vmin < 0.0:
            return math.inf, "negative"
        err /= self.r_in
        if math.isnan(err):
            return math.inf, "relax"
        if err > self.tol:
            return err, ""  # rejected anyway: spare the corrector's equilibration
        xc[:] = xp
        try:
            if not self._equilibrate(dyn, xc, rc, state.box, state.tilt):
                return math.inf, "relax"
        except StateOutOfRange:
            return math.inf, "relax"
        if dyn.moves_positions and h > self.h_event:
            # a rearrangement: a bubble moved far, or the equilibrations had to follow a
            # slow avalanche (FIRE, after Newton found no descent)
            if (self._fire_used > self.avalanche
                    or float(np.sqrt(((xc - x) ** 2).sum(axis=1)).max()) > self.jump):
                return err, "jump"
        return err, ""

    def _land(self, dyn, state, h, err, v_rm):
        """As :meth:`PC2._land`: retake an accepted step that takes a bubble below ``v_rm``
        so that it ends on the crossing."""
        vol, vc = state.vol, self._vc
        if not vc.size or float(vc.min()) >= v_rm:
            return h, err, None
        theta, idx = _first_crossing(vol, vc, self.fv, self._fvp, h, v_rm, True)
        if not idx.size:
            return h, err, None
        ids = state.ids[idx].copy()
        if theta >= 1.0 - 1e-12:
            return h, err, ids
        bufs = (self._xc, self._vc, self._rc, self._fxp, self._fvp)
        keep = [a.copy() for a in bufs]
        h_land = max(h * theta, 1e-12 * h)
        err_land, why = self._attempt(dyn, state, h_land)
        if err_land <= self.tol and not why:
            return h_land, err_land, ids
        self.stats.rejected += 1
        for dst, src in zip(bufs, keep, strict=True):
            dst[:] = src
        return h, err, None

    def step(self, dyn: StageDynamics, state: State, t_limit: float = math.inf,
             r_remove: float = 0.0) -> float:
        """Advance one accepted step (landed on ``t_limit`` or a removal crossing, as pc2);
        returns its size in mechanical-time units (``dt*/epsilon``)."""
        self._ensure_current(dyn, state)
        self.landed = None
        while True:
            h = min(self.h, self.dt_max)
            clipped = False
            if state.t + h >= t_limit:
                h = t_limit - state.t
                clipped = True
            if not clipped and state.t + h == state.t:
                raise StepSizeFloor(
                    f"quasistatic step {h * self.eps:g} (t*) is below the resolution of the "
                    f"clock at t={state.t:.6g}: the run would not advance")
            err, why = self._attempt(dyn, state, h)
            if err <= self.tol and not why:
                break
            self.stats.rejected += 1
            if why in ("relax", "jump", "negative"):
                factor = 0.25
            else:
                factor = max(0.2, 0.9 * (self.tol / err) ** (1 / 3))
            self.h = h * factor
            if why == "jump":  # the event is taken at a step of dt_star_event
                self.h = min(self.h, self.h_event * (1.0 - 1e-12))
            if self.h < self.dt_min:
                what = {"relax": "the equilibration failed (FIRE did not reach ftol within "
                                 "integrator.quasistatic.max_relax_steps)",
                        "negative": "a volume would turn negative",
                        "": f"error {err:.3g} > tol {self.tol:g}"}.get(why, why)
                raise StepSizeFloor(
                    f"quasistatic step fell below dt_star_min="
                    f"{self.dt_min * self.eps:g} (t*) at t*-clock t={state.t:.6g}: {what}; "
                    "loosen integrator.quasistatic.tol or ftol, raise max_relax_steps, or "
                    "lower dt_star_min")
        landed = None
        if r_remove > 0.0:
            v_rm = volume_prefactor(state.dim) * r_remove ** state.dim
            h_full = h
            h, err, landed = self._land(dyn, state, h, err, v_rm)
            if h < h_full:
                self.stats.rejected += 1
                clipped = False
            self.landed = landed
        shortened = landed is not None and h < min(self.h, self.dt_max)
        event = False
        if dyn.moves_positions:
            event = (self._fire_used > self.avalanche or float(np.sqrt(
                ((self._xc - state.x) ** 2).sum(axis=1)).max()) > self.jump)
            self.events += int(event)
            state.x[:] = self._xc
        state.vol[:] = self._vc
        state.rad[:] = self._rc
        state.t = t_limit if clipped else state.t + h
        self.stats.accept(h, clipped or shortened)
        self.h_prev = h
        spare = self.fv_prev if self.fv_prev is not None else np.zeros_like(state.vol)
        self.fv_prev, self.fv = self.fv, spare
        self._refresh(dyn, state)
        if event:
            self.fv_prev = None  # the rates jumped: restart the history (Euler predictor)
        if not (clipped or shortened):
            self.h = h * (2.0 if err == 0.0 else
                          min(2.0, max(0.2, 0.9 * (self.tol / err) ** (1 / 3))))
        return h

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        d = super().state_dict()
        d["qs_scalars"] = np.array([self.h, self.h_prev, self.fmax, self.events,
                                    self.eq.total_steps, self.eq.calls, self.eq.newton_total])
        if self.fv_prev is not None:
            d["qs_fv_prev"] = self.fv_prev
        d.update(self.eq.state_dict())
        return d

    def load_state_dict(self, d: dict, state: State) -> None:
        super().load_state_dict(d, state)
        a = d["qs_scalars"]
        self.h, self.h_prev, self.fmax = float(a[0]), float(a[1]), float(a[2])
        self.events, self.eq.total_steps, self.eq.calls = int(a[3]), int(a[4]), int(a[5])
        self.eq.newton_total = int(a[6])
        self.fv_prev = np.array(d["qs_fv_prev"]) if "qs_fv_prev" in d else None
        self.eq.load_state_dict(d)

    def summary_extra(self) -> dict:
        """The summary's ``integrator.quasistatic``: equilibrations, FIRE steps, steps that
        took a rearrangement, the current largest force (F0)."""
        return {"quasistatic": {"relaxations": self.eq.calls,
                                "newton_steps": self.eq.newton_total,
                                "factorizations": self.eq.factorizations,
                                "fire_steps": self.eq.total_steps,
                                "events": self.events, "max_force": self.fmax}}
