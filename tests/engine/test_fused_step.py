"""The fused step loops (one pass per stage of a pc2 or euler step, with the pair list's skin
test) give the bits of the separate loops they replace, on one thread and on several, and
the shift they hand to the pair list is the one it would compute itself (or is ignored)."""

import math

import numba
import numpy as np
import pytest

import foamlab
from foamlab.engine import integrators as it
from foamlab.engine import neighbors as nb
from foamlab.engine.geometry import radii_from_volumes
from foamlab.engine.parallel import use_threads

from .helpers import random_foam

THREADS = sorted({1, numba.config.NUMBA_NUM_THREADS})


@pytest.fixture(autouse=True)
def small_minima(monkeypatch):
    """Arrays of test size take the threaded loops on several threads."""
    monkeypatch.setattr(it, "MIN_BUBBLES", 1000)


def same(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


def arrays(dim, n, seed=3, bad=None):
    rng = np.random.default_rng(seed)
    x, fx, fxo, xr = (rng.normal(size=(n, dim)) for _ in range(4))
    vol = rng.random(n) + 0.05
    fv, fvo = rng.normal(size=n) * 0.1, rng.normal(size=n) * 0.1
    rad = np.empty(n)
    radii_from_volumes(vol, dim, rad)
    rr = rad * (0.9 + 0.2 * rng.random(n))
    if bad == "nan":
        fx[n // 3, 0] = np.nan
        fv[n // 2] = np.nan
    elif bad == "inf":
        fx[n - 2, dim - 1] = np.inf
        fvo[7] = -np.inf
    elif bad == "negative":
        fv[n // 4] = -1e3  # a volume driven below 0
    return x, fx, fxo, xr, vol, fv, fvo, rad, rr


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("bad", [None, "nan", "inf", "negative"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mx,mv", [(True, True), (True, False), (False, True)])
def test_predictor_is_the_separate_loops(dim, mx, mv, bad, threads):
    n = 9001  # strips of STRIP bubbles and a ragged end
    x, fx, fxo, xr, vol, fv, fvo, rad, rr = arrays(dim, n, bad=bad)
    ha, hb = 0.37, -0.11
    # the separate loops, as pc2 ran them before
    xp0, vp0, rp0 = np.empty_like(x), np.empty_like(vol), np.empty_like(rad)
    if mx:
        it.ab2_predict(x, fx, fxo, ha, hb, xp0)
    else:
        xp0[:] = x
    if mv:
        it.ab2_predict(vol, fv, fvo, ha, hb, vp0)
        radii_from_volumes(vp0, dim, rp0)
    else:
        vp0[:] = vol
        rp0[:] = rad
    ok0 = not (mv and not float(vp0.min()) >= 0.0)
    shift0 = nb.max_shift(xp0, xr, rp0, rr)
    xp, vp, rp = (np.full_like(a, 7.0) for a in (x, vol, rad))
    with use_threads(threads):
        ok, shift = it.pc2_predict(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp,
                                   (xr, rr), mx, mv)
        assert it.pc2_predict(x, fx, fxo, vol, fv, fvo, rad, ha, hb, np.empty_like(x),
                              np.empty_like(vol), np.empty_like(rad), None, mx, mv)[1] == 0.0
    assert same(xp, xp0) and same(vp, vp0) and same(rp, rp0)
    assert ok == ok0 and same(shift, shift0)
    if bad == "negative" and mv:
        assert not ok


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("bad", [None, "nan", "inf", "negative"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mx,mv", [(True, True), (True, False), (False, True)])
def test_corrector_is_the_separate_loops(dim, mx, mv, bad, threads):
    n = 9001
    x, fx, fxp, xr, vol, fv, fvp, rad, rr = arrays(dim, n, seed=5, bad=bad)
    rng = np.random.default_rng(11)
    xp = x + 1e-3 * rng.normal(size=x.shape)
    rp = rad * (1 + 1e-3 * rng.normal(size=n))
    hh = 0.21
    xc0, vc0, rc0 = np.empty_like(x), np.empty_like(vol), np.empty_like(rad)
    xerr0 = it.trapezoid_correct(x, fx, fxp, hh, xp, xc0) if mx else 0.0
    if mv:
        vmin0, rerr0 = it.trapezoid_correct_volumes(vol, fv, fvp, hh, rp, vc0, rc0, dim)
        npmin0 = float(vc0.min())
    shift0 = nb.max_shift(xc0 if mx else x, xr, rc0 if mv else rad, rr)
    xc, vc, rc = (np.full_like(a, 7.0) for a in (x, vol, rad))
    with use_threads(threads):
        xerr, vmin, npmin, rerr, shift = it.pc2_correct(x, fx, fxp, vol, fv, fvp, rad, hh, xp,
                                                        rp, xc, vc, rc, (xr, rr), mx, mv)
    if mx:
        assert same(xc, xc0) and same(xerr, xerr0)
        if bad in ("nan", "inf"):
            assert xerr == math.inf
    else:
        assert (xc == 7.0).all()  # positions that do not move are not written
    if mv:
        assert same(vc, vc0) and same(rc, rc0) and same(vmin, vmin0) and same(rerr, rerr0)
        assert same(npmin, npmin0)  # numpy's min: NaN where a volume is
        if bad == "nan":
            assert math.isnan(npmin) and not math.isnan(vmin)
    else:
        assert (vc == 7.0).all() and (rc == 7.0).all()
    assert same(shift, shift0)


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("dim", [2, 3])
def test_euler_check_is_axpy_finite_and_the_stepped_shift(dim, threads):
    n = 9001
    x, f, _, xr, vol, _, _, rad, rr = arrays(dim, n, seed=8)
    h = 0.013
    x1 = x.copy()
    it.axpy(h, f, x1)
    x0 = x.copy()
    with use_threads(threads):
        fin, shift = it.euler_check(x, f, h, rad, (xr, rr))
        assert fin and fin == it.axpy_finite(h, f, x)
        assert same(x, x0)  # only read
        assert same(shift, nb.max_shift(x1, xr, rad, rr))  # the stepped state's
        assert it.euler_check(x, f, h, rad, None) == (True, 0.0)
        for bad in (np.nan, np.inf):
            g = f.copy()
            g[n - 3, dim - 1] = bad
            assert not it.euler_check(x, g, h, rad, None)[0]
            assert not it.axpy_finite(h, g, x)


def _shift_reference(x, xr, rad, rr):
    """max_i (|x_i - xr_i| + max(R_i - R_ref_i, 0)) by numpy, the same operations in the same
    order per bubble; a NaN shift never wins, and the maximum is 0 at least."""
    d = x - xr
    d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    if x.shape[1] == 3:
        d2 = d2 + d[:, 2] * d[:, 2]
    g = rad - rr
    u = np.sqrt(d2) + np.where(g > 0.0, g, 0.0)
    u = u[~np.isnan(u)]
    return max(0.0, float(u.max())) if u.size else 0.0


@pytest.mark.parametrize("dim", [2, 3])
def test_shift_loops_give_the_numpy_shift_across_strips_and_with_nan_and_inf(dim):
    """The shift loops (a strip's shifts, then their maximum on the bits) against numpy: at
    sizes around the strip's, with NaN and infinite positions and radii; and the euler check
    (finite, the stepped state's shift) against numpy's x + h f."""
    rng = np.random.default_rng(17)
    s = nb.SHIFT_STRIP
    with np.errstate(invalid="ignore", over="ignore"):
        for n in (0, 1, s - 1, s, s + 1, 3 * s + 7):
            for case in ("plain", "nan", "inf", "nan radius", "all nan"):
                x = rng.normal(size=(n, dim))
                xr = x + 0.01 * rng.normal(size=(n, dim))
                rad = rng.random(n) + 0.5
                rr = rad + 0.01 * rng.normal(size=n)
                if n and case == "nan":
                    x[rng.integers(0, n, 3), rng.integers(0, dim, 3)] = np.nan
                if n and case == "inf":
                    x[n // 2, 0] = np.inf
                if n and case == "nan radius":
                    rad[rng.integers(0, n, 3)] = np.nan
                if case == "all nan":
                    x[:] = np.nan
                want = _shift_reference(x, xr, rad, rr)
                got = nb._max_shift(x, xr, rad, rr)
                assert same(got, want), (n, case, got, want)
                if n > 2:  # a range that starts and ends inside strips
                    got = nb._max_shift_range(x, xr, rad, rr, np.int64(1), n - 1)
                    assert same(got, _shift_reference(x[1:-1], xr[1:-1], rad[1:-1],
                                                      rr[1:-1]))
                f = rng.normal(size=(n, dim))
                if n and case == "inf":
                    f[n // 3, dim - 1] = -np.inf  # a stepped position not finite
                h = 0.3
                fin, shift = it._euler_check(xr, f, h, rad, x, rr, True)
                stepped = xr + h * f
                assert fin == bool(np.isfinite(stepped).all()), (n, case)
                assert same(shift, _shift_reference(stepped, x, rad, rr)), (n, case)
                assert it._euler_check(xr, f, h, rad, x, rr, False) == (fin, 0.0)


def test_a_shift_from_before_a_rebuild_or_another_box_is_not_used():
    x, rad, box, pl = random_foam(2, 400, seed=2, skin=0.3)
    far = x.copy()
    far[5] += 0.8 * pl.skin  # a shift beyond the skin: the list must be rebuilt
    v, xr, rr = pl.shift_reference(x.shape[0])
    assert not pl.is_valid(far, rad, box, 0.0)
    assert pl.is_valid(far, rad, box, 0.0, shift=(v, 0.0))  # a hint is trusted when current
    for change in ("build", "drop"):
        q = nb.PairList(pl.skin)
        q.build(x.copy(), rad, box, 0.0)
        v = q.version
        if change == "build":
            q.build(x.copy(), rad, box, 0.0)
            y, r = far, rad
        else:
            q.drop_particle(0)
            y, r = far[1:], rad[1:]
        assert q.version != v
        assert not q.is_valid(y, r, box, 0.0, shift=(v, 0.0))  # stale: computed here
    stretched = box * np.array([1.001, 1.0])
    assert not pl.is_valid(far, rad, stretched, 0.0, shift=(pl.version, 0.0))
    assert pl.shift_reference(x.shape[0] + 1) is None


@pytest.mark.parametrize("method", ["pc2", "euler"])
def test_every_hint_a_run_hands_over_is_the_true_shift(monkeypatch, method):
    """Whenever the pair list is given a current shift, it equals the one it would compute:
    a coarsening run with removals (pc2 lands steps on them and may retake a step), and an
    euler relaxation (euler hands a shift over where positions alone move)."""
    seen = []
    real = nb.PairList.is_valid

    def checked(self, x, rad, box, tilt, shift=None):
        if shift is not None and shift[0] == self.version and self._x_ref is not None \
                and self._x_ref.shape == x.shape:
            assert shift[1] == nb.max_shift(x, self._x_ref, rad, self._rad_ref)
            seen.append(shift[1])
        return real(self, x, rad, box, tilt, shift)

    monkeypatch.setattr(nb.PairList, "is_valid", checked)
    integ = {"method": "pc2", "tol": 1e-5} if method == "pc2" else {"method": "euler",
                                                                     "dt": 0.1}
    scene = {
        "name": "hint", "seed": 3, "dim": 2, "n": 60, "phi": 0.88,
        "radius": {"mean": 0.01, "cv": 0.3},
        "physics": {"epsilon": 0.05, "r_min": 0.15},
        "integrator": integ,
        "stages": [{"effects": ["elastic", "gas_film"], "until": {"n_below": 45, "t_star": 40}}],
    }
    if method == "euler":
        scene["stages"] = [{"effects": ["elastic"], "until": {"t": 60}}]
    res = foamlab.run(scene)
    if method == "pc2":
        assert min(res.series["N"]) < 50  # bubbles were removed on the way
    assert len(seen) > 20
