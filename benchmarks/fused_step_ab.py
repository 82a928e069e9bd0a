"""The fused step loops against the separate per-array loops they replaced, in one process.

``python benchmarks/fused_step_ab.py loops`` times the loops alone (min over calls, µs), 2D and
3D at N = 10^4, 10^5, 10^6: the pc2 predictor (two AB2 loops, radii, numpy's ``min``, the skin
shift) against :func:`foamlab.engine.integrators.pc2_predict`, the corrector likewise against
:func:`pc2_correct`, and euler's finite test, update and shift against :func:`euler_check`
and the update.

``python benchmarks/fused_step_ab.py steps DIM N euler|pc2 THREADS [STEPS]`` runs one
simulation (the engine benchmark's random foam, 20 steps first) and takes each step with the
old loops or the new ones at random (the same trajectory either way: the loops give the same
bits), timing the steps without a pair-list build (the build is the same code in both, and
would otherwise decide the comparison by where it falls); prints ms per step of each and
their ratio. The old loops are kept here, as functions, only for this comparison.
"""

from __future__ import annotations

import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "backend"))

import numpy as np  # noqa: E402

from foamlab.engine import integrators as it  # noqa: E402
from foamlab.engine import neighbors as nb  # noqa: E402
from foamlab.engine.errors import StateOutOfRange, UnstableStep  # noqa: E402
from foamlab.engine.geometry import radii_from_volumes  # noqa: E402
from foamlab.engine.parallel import use_threads  # noqa: E402


def _best(f, reps):
    best = math.inf
    for _ in range(reps):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return 1e6 * best


def loops() -> None:
    rng = np.random.default_rng(0)
    print("| dim | N | predictor old → new (µs) | corrector | euler check + update |")
    print("|---|---|---|---|---|")
    for dim in (2, 3):
        for n in (10_000, 100_000, 1_000_000):
            t = _loops_at(dim, n, rng)
            print(f"| {dim}D | {n} | {t[0]:.0f} → {t[1]:.0f} | {t[2]:.0f} → {t[3]:.0f} | "
                  f"{t[4]:.0f} → {t[5]:.0f} |", flush=True)


def _loops_at(dim, n, rng):
    x, fx, fxo = (rng.random((n, dim)) for _ in range(3))
    fx *= 1e-3
    fxo *= 1e-3
    vol = rng.random(n) + 0.5
    fv, fvo = rng.random(n) * 1e-3, rng.random(n) * 1e-3
    rad = np.empty(n)
    radii_from_volumes(vol, dim, rad)
    xr, rr = x + 1e-4, rad.copy()
    xp, xc = np.empty_like(x), np.empty_like(x)
    vp, rp, vc, rc = (np.empty(n) for _ in range(4))

    def old_pred():
        it.ab2_predict(x, fx, fxo, 0.1, 0.05, xp)
        it.ab2_predict(vol, fv, fvo, 0.1, 0.05, vp)
        radii_from_volumes(vp, dim, rp)
        float(vp.min())
        nb.max_shift(xp, xr, rp, rr)

    def new_pred():
        it.pc2_predict(x, fx, fxo, vol, fv, fvo, rad, 0.1, 0.05, xp, vp, rp, (xr, rr), True,
                       True)

    def old_corr():
        it.trapezoid_correct(x, fx, fxo, 0.05, xp, xc)
        it.trapezoid_correct_volumes(vol, fv, fvo, 0.05, rp, vc, rc, dim)
        float(vc.min())
        nb.max_shift(xc, xr, rc, rr)

    def new_corr():
        it.pc2_correct(x, fx, fxo, vol, fv, fvo, rad, 0.05, xp, rp, xc, vc, rc, (xr, rr),
                       True, True)

    def old_eul():
        it.axpy_finite(0.1, fx, x)
        it.axpy(0.0, fx, xc)
        nb.max_shift(xc, xr, rad, rr)

    def new_eul():
        it.euler_check(x, fx, 0.1, rad, (xr, rr))
        it.axpy(0.0, fx, xc)

    fs = (old_pred, new_pred, old_corr, new_corr, old_eul, new_eul)
    for f in fs:
        f()
    reps = 200 if n <= 100_000 else 20
    return [_best(f, reps) for f in fs]


def _old_attempt(self, dyn, state, h):
    """PC2._attempt with the separate loops (the code before the fused ones)."""
    mx, mv = dyn.moves_positions, dyn.moves_volumes
    x, vol, rad = state.x, state.vol, state.rad
    xp, vp, rp, xc, vc, rc = self._xp, self._vp, self._rp, self._xc, self._vc, self._rc
    if self.fx_prev is not None:
        r = h / self.h_prev
        a, b = 1.0 + 0.5 * r, -0.5 * r
    else:
        a, b = 1.0, 0.0
    fxo = self.fx_prev if b != 0.0 else self.fx
    fvo = self.fv_prev if b != 0.0 else self.fv
    if mx:
        it.ab2_predict(x, self.fx, fxo, h * a, h * b, xp)
    else:
        xp[:] = x
    if mv:
        it.ab2_predict(vol, self.fv, fvo, h * a, h * b, vp)
        radii_from_volumes(vp, state.dim, rp)
    else:
        vp[:] = vol
        rp[:] = rad
    self._hint_c = None
    if mv and vp.size and not float(vp.min()) >= 0.0:
        return math.inf
    try:
        dyn.evaluate(state.t + h, xp, rp, state.box, state.tilt, self._fxp, self._fvp)
    except StateOutOfRange:
        self._fxp[:] = 0.0
        self._fvp[:] = 0.0
        return math.inf
    err = 0.0
    if mx:
        err = it.trapezoid_correct(x, self.fx, self._fxp, 0.5 * h, xp, xc)
    if mv:
        vmin, rerr = it.trapezoid_correct_volumes(vol, self.fv, self._fvp, 0.5 * h, rp, vc, rc,
                                                  state.dim)
        err = math.inf if vmin < 0.0 else max(err, rerr)
        self._vmin_c = float(vc.min())
    err /= self.r_in
    return math.inf if math.isnan(err) else err


def _old_euler(self, dyn, state, t_limit=math.inf, r_remove=0.0):
    """Euler.step of a stage that moves positions only, with the separate loops."""
    self._ensure_current(dyn, state)
    self.landed = None
    h = min(self.dt, t_limit - state.t)
    clipped = h < self.dt
    if not it.axpy_finite(h, self.fx, state.x):
        raise UnstableStep("non-finite positions")
    it.axpy(h, self.fx, state.x)
    state.t = state.t + h if not clipped else t_limit
    self.stats.accept(h, clipped)
    self._refresh(dyn, state)
    return h


def random_ab_steps(sim, dyn, use, variants, count, seed=7):
    """Steps of one run, each taken by one of two ``variants`` at random (``use(v)`` switches
    to v; both must give the same trajectory), after three steps of each in turn to load
    their kernels. Returns ({variant: [ms of each step]}, the count of steps left out because
    they built the pair list: the build is the same code in both and would otherwise decide
    the comparison by where it falls)."""
    times = {v: [] for v in variants}
    builds = 0
    rng = np.random.default_rng(seed)
    for v in variants * 2:
        use(v)
        for _ in range(3):
            sim.integrator.step(dyn, sim.state)
    for _ in range(count):
        v = variants[int(rng.random() >= 0.5)]
        use(v)
        b0 = sim.pairs.n_builds
        t = time.perf_counter()
        sim.integrator.step(dyn, sim.state)
        dt = time.perf_counter() - t
        if sim.pairs.n_builds != b0:
            builds += 1
            continue
        times[v].append(1e3 * dt)
    return times, builds


def steps(dim: int, n: int, method: str, threads: int, count: int) -> None:
    from bench_engine import _sim

    pc2 = method == "pc2"
    sim, dyn = _sim(n, dim, 0.9 if dim == 2 else 0.72,
                    ("elastic", "gas_film") if pc2 else ("elastic",),
                    {"method": "pc2", "tol": 1e-6} if pc2 else None)
    variants = {"old": (_old_attempt, _old_euler), "new": (it.PC2._attempt, it.Euler.step)}

    def use(v):
        it.PC2._attempt, it.Euler.step = variants[v]

    with use_threads(threads):
        for _ in range(20):
            sim.integrator.step(dyn, sim.state)
        times, builds = random_ab_steps(sim, dyn, use, ("old", "new"), count)
    old, new = (float(np.mean(times[v])) if times[v] else math.nan for v in ("old", "new"))
    print(f"| {dim}D {method} | {n} | {threads} | {old:.2f} | {new:.2f} | {old / new:.3f} | "
          f"{len(times['old'])} / {len(times['new'])} ({builds} with a build left out) |",
          flush=True)


def main(argv) -> None:
    if argv and argv[0] == "loops":
        loops()
    elif argv and argv[0] == "steps" and len(argv) >= 5:
        steps(int(argv[1]), int(argv[2]), argv[3], int(argv[4]),
              int(argv[5]) if len(argv) > 5 else 200)
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
