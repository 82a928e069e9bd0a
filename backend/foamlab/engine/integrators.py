"""Time integrators over positions and gas volumes together (docs/model.md §3).

- :class:`PC2`: adaptive second-order predictor–corrector, PECE form: Adams–Bashforth-2
  predictor (variable step), trapezoidal corrector, error = max |predicted - corrected| over
  all moved coordinates and radii in units of ``<R_in>``; a step is rejected and shrunk when
  the error exceeds ``tol`` (or a volume would become negative) and grown when well below
  (factor ``0.9 (tol/err)^(1/3)`` clipped to [0.2, 2]). A floor ``dt_min`` stops the run with
  :class:`StepSizeFloor` instead of stalling.
- :class:`Euler`: fixed step ``dt`` (explicit forward Euler), for comparisons.

Removal crossings (both): ``step(..., r_remove=R)`` with ``R > 0`` (a stage that moves volumes)
lands a step on the time a bubble's volume falls to ``V_rm = c_D R^D``: when an accepted step
takes some bubble from above ``V_rm`` to below it, the crossing is located within the step on
the step's own polynomial in V (pc2: the quadratic whose ends are the trapezoid's, with the
rates at both ends; euler: the straight line) and the step is retaken, shorter, ending there.
That bubble (and any other crossing at the same time) is then handed to the removal
(:meth:`Integrator.take_landed`, by id), so removal times carry the trajectory's error (second
order for pc2) instead of up to one whole step. A landed step does not change the next step's
size (like a step shortened onto a time limit); several crossings in one step are landed one
after the other, the earliest first; when a retaken pc2 step fails its error test the
original step is kept (removal at its end, the behaviour without location).

Both keep ``f_n = f(t_n, y_n)`` of the current state, so each accepted step costs two
right-hand-side evaluations (PC2) or one (Euler). :meth:`reset` forgets the history (after a
bubble removal or at a stage change). The stage's dynamics owns the housekeeping (box
schedule, pair list, memory order: :meth:`StageDynamics.upkeep`); an integrator only re-indexes
the rates it stores when told to. Every way a step cannot be taken raises a subclass of
:class:`IntegrationStopped` (:mod:`foamlab.engine.errors`), whose ``stop_reason`` the run
reports. No step can make the state non-finite: Euler checks its update before applying it, and
PC2 rejects (and shrinks) a step whose prediction or correction is not finite; a state that
turns non-finite anyway (a box deformed into nonsense) stops the run as "unstable" before it
reaches a kernel that indexes by positions (:class:`~foamlab.engine.errors.NonFiniteState`).
A step too small to advance the clock (``t + h == t``) stops the run as "step_floor".

Each stage of a step is one pass over the bubbles (:func:`pc2_predict`, :func:`pc2_correct`,
:func:`euler_check` before euler's update: the values of the separate per-array loops, bit
for bit), which also computes the new state's shift from the pair list's build, so the list's
skin test (:meth:`~foamlab.engine.neighbors.PairList.is_valid`) does not read the arrays
again.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .dynamics import StageDynamics
from .errors import IntegrationStopped as IntegrationStopped  # re-exported (the base)
from .errors import StateOutOfRange, StepSizeFloor, UnstableStep
from .geometry import _radii_range, radii_from_volumes, volume_prefactor
from .neighbors import SHIFT_STRIP, _max_shift_range, _strip_max
from .parallel import BUBBLE_BLOCK, MIN_BUBBLES, MIN_VALUES, threaded, threads
from .state import State

# The fused per-coordinate loops. Each has a threaded twin (``_par``, numba prange over
# blocks of BUBBLE_BLOCK values) used for long arrays when several threads are allowed; a
# loop writes disjoint elements and reduces only by max, min or "all", so both give the same
# bits (:mod:`foamlab.engine.parallel`).


@njit(cache=True)
def _axpy_range(a, xf, yf, lo, hi):
    for k in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        yf[k] += a * xf[k]


@njit(cache=True)
def _axpy(a, x, y):
    _axpy_range(a, x.reshape(-1), y.reshape(-1), np.int64(0), x.size)


@njit(parallel=True, cache=True)
def _axpy_par(a, x, y):
    xf = x.reshape(-1)
    yf = y.reshape(-1)
    n = xf.shape[0]
    for b in prange((n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK):
        _axpy_range(a, xf, yf, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))


def axpy(a, x, y):
    """y += a * x in place (any shape, C-contiguous)."""
    (_axpy_par if threaded(x.size, MIN_VALUES) else _axpy)(a, x, y)


@njit(cache=True)
def _ab2_range(yf, ff, fo, ha, hb, of, lo, hi):
    for k in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        of[k] = yf[k] + (ha * ff[k] + hb * fo[k])


@njit(cache=True)
def _ab2_predict(y, f, f_old, ha, hb, out):
    _ab2_range(y.reshape(-1), f.reshape(-1), f_old.reshape(-1), ha, hb, out.reshape(-1),
               np.int64(0), y.size)


@njit(parallel=True, cache=True)
def _ab2_predict_par(y, f, f_old, ha, hb, out):
    yf, ff, fo, of = y.reshape(-1), f.reshape(-1), f_old.reshape(-1), out.reshape(-1)
    n = yf.shape[0]
    for b in prange((n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK):
        _ab2_range(yf, ff, fo, ha, hb, of, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))


def ab2_predict(y, f, f_old, ha, hb, out):
    """out = y + ha f + hb f_old (flattened; AB2 with ha = h(1 + r/2), hb = -h r/2)."""
    (_ab2_predict_par if threaded(y.size, MIN_VALUES) else _ab2_predict)(y, f, f_old, ha, hb,
                                                                         out)


@njit(cache=True)
def _trap_range(yf, ff, fpf, half_h, ypf, of, lo, hi):
    """(max |yp - out|, all finite) over [lo, hi)."""
    err = 0.0
    finite = True
    for k in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        v = yf[k] + half_h * (ff[k] + fpf[k])
        of[k] = v
        e = abs(ypf[k] - v)
        if e > err:
            err = e
        elif not e <= err:  # NaN
            finite = False
    return err, finite


@njit(cache=True)
def _trapezoid_correct(y, f, fp, half_h, yp, out):
    err, finite = _trap_range(y.reshape(-1), f.reshape(-1), fp.reshape(-1), half_h,
                              yp.reshape(-1), out.reshape(-1), np.int64(0), y.size)
    return err if finite and err < math.inf else math.inf


@njit(parallel=True, cache=True)
def _trapezoid_correct_par(y, f, fp, half_h, yp, out):
    yf, ff, fpf, ypf, of = y.reshape(-1), f.reshape(-1), fp.reshape(-1), yp.reshape(-1), \
        out.reshape(-1)
    n = yf.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    errs = np.zeros(nb)
    fin = np.ones(nb, np.bool_)
    for b in prange(nb):
        errs[b], fin[b] = _trap_range(yf, ff, fpf, half_h, ypf, of, b * BUBBLE_BLOCK,
                                      min(n, (b + 1) * BUBBLE_BLOCK))
    err = 0.0
    finite = True
    for b in range(nb):
        err = max(err, errs[b])
        finite = finite and fin[b]
    return err if finite and err < math.inf else math.inf


def trapezoid_correct(y, f, fp, half_h, yp, out):
    """out = y + h/2 (f + fp); returns max |yp - out| (inf if a value is not finite)."""
    kern = _trapezoid_correct_par if threaded(y.size, MIN_VALUES) else _trapezoid_correct
    return kern(y, f, fp, half_h, yp, out)


@njit(cache=True)
def _trapv_range(vol, f, fp, half_h, rp, v_out, r_out, dim, lo, hi):
    """(min corrected volume, max |R_p - R_c|, all finite) over [lo, hi)."""
    c = 1.0 / math.pi if dim == 2 else 3.0 / (4.0 * math.pi)
    vmin = math.inf
    err = 0.0
    finite = True
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        v = vol[i] + half_h * (f[i] + fp[i])
        v_out[i] = v
        if v < vmin:
            vmin = v
        if v > 0.0:
            r = math.sqrt(v * c) if dim == 2 else (v * c) ** (1.0 / 3.0)
        else:
            r = 0.0
        r_out[i] = r
        e = abs(rp[i] - r)
        if e > err:
            err = e
        elif not e <= err:  # NaN
            finite = False
    return vmin, err, finite


@njit(cache=True)
def _trapezoid_correct_volumes(vol, f, fp, half_h, rp, v_out, r_out, dim):
    vmin, err, finite = _trapv_range(vol, f, fp, half_h, rp, v_out, r_out, dim, np.int64(0),
                                     vol.shape[0])
    if not finite or not err < math.inf:
        err = math.inf
    return vmin, err


@njit(parallel=True, cache=True)
def _trapezoid_correct_volumes_par(vol, f, fp, half_h, rp, v_out, r_out, dim):
    n = vol.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    vmins = np.zeros(nb)
    errs = np.zeros(nb)
    fin = np.ones(nb, np.bool_)
    for b in prange(nb):
        vmins[b], errs[b], fin[b] = _trapv_range(vol, f, fp, half_h, rp, v_out, r_out, dim,
                                                 b * BUBBLE_BLOCK,
                                                 min(n, (b + 1) * BUBBLE_BLOCK))
    vmin = math.inf
    err = 0.0
    finite = True
    for b in range(nb):
        if vmins[b] < vmin:
            vmin = vmins[b]
        err = max(err, errs[b])
        finite = finite and fin[b]
    if not finite or not err < math.inf:
        err = math.inf
    return vmin, err


def trapezoid_correct_volumes(vol, f, fp, half_h, rp, v_out, r_out, dim):
    """Corrected volumes and radii; returns (min corrected volume, max |R_p - R_c|), the
    error inf if a value is not finite."""
    kern = _trapezoid_correct_volumes_par if threaded(vol.shape[0], MIN_BUBBLES) else \
        _trapezoid_correct_volumes
    return kern(vol, f, fp, half_h, rp, v_out, r_out, dim)


# The fused step loops: one pass over the bubbles per stage of a step instead of one per
# array (positions, volumes, radii, the minimum and the pair list's skin test), so one
# parallel region instead of four or five and fewer passes over memory. The pass goes
# through strips of STRIP bubbles, and on each strip runs the separate loops above (each
# simple enough to vectorise) while the strip is in the cache: the same code on the same
# elements, and reductions that are maxima, minima and "all", so the values are those of the
# separate loops, bit for bit. (One loop over the bubbles doing everything per bubble
# measured 0.6-0.8x the separate loops at N = 10^4: it does not vectorise.) ``sh``: also the
# largest shift of the new state from the pair list's build (``xr``, ``rr``: its positions
# and radii), as :func:`foamlab.engine.neighbors.max_shift` computes it.

STRIP = 4096  # bubbles per strip of a fused step loop
# The threaded fused loops cut the bubbles into one equal share per thread: they write
# disjoint elements and reduce by maxima, minima and "all" only, so their results do not
# depend on the partition (blocks of BUBBLE_BLOCK bubbles gave the 2 threads at N = 10^5
# 65 536 and 34 464 bubbles).


@njit(cache=True)
def _all_and_max(flags, part):
    """(all flags, the largest of part, 0 at least): the shares of a threaded fused loop."""
    ok = True
    best = 0.0
    for b in range(flags.shape[0]):
        ok = ok and flags[b]
        if part[b] > best:
            best = part[b]
    return ok, best


@njit(cache=True)
def _copy_range(src, dst, lo, hi):
    for k in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        dst[k] = src[k]


@njit(cache=True)
def _predict_range(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr, mx, mv, sh, lo,
                   hi):
    """Bubbles [lo, hi) of :func:`pc2_predict`: (no predicted volume below 0, max shift)."""
    dim = x.shape[1]
    xf, xpf = x.reshape(-1), xp.reshape(-1)
    ok = True
    best = 0.0
    for a in range(lo, hi, STRIP):
        e = min(hi, a + STRIP)
        if mx:
            _ab2_range(xf, fx.reshape(-1), fxo.reshape(-1), ha, hb, xpf, a * dim, e * dim)
        else:
            _copy_range(xf, xpf, a * dim, e * dim)
        if mv:
            _ab2_range(vol, fv, fvo, ha, hb, vp, a, e)
            for i in range(np.uint64(a), np.uint64(e)):
                if not vp[i] >= 0.0:  # negative or NaN
                    ok = False
            _radii_range(vp, dim, rp, a, e)
        else:
            _copy_range(vol, vp, a, e)
            _copy_range(rad, rp, a, e)
        if sh:
            best = max(best, _max_shift_range(xp, xr, rp, rr, a, e))
    return ok, best


@njit(cache=True)
def _pc2_predict(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr, mx, mv, sh):
    return _predict_range(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr, mx, mv,
                          sh, np.int64(0), x.shape[0])


@njit(parallel=True, cache=True)
def _pc2_predict_par(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr, mx, mv, sh,
                     k):
    n = x.shape[0]
    nb = max(1, min(n, k))  # one share per thread
    oks = np.ones(nb, np.bool_)
    part = np.zeros(nb)
    for b in prange(nb):
        oks[b], part[b] = _predict_range(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr,
                                         rr, mx, mv, sh, b * n // nb,
                                         (b + 1) * n // nb)
    return _all_and_max(oks, part)


def pc2_predict(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, refs, mx, mv):
    """The predictor of a pc2 step in one pass: ``xp = x + ha fx + hb fxo`` (or ``x`` if
    positions do not move), ``vp`` likewise and ``rp = R(vp)`` (or ``vol``, ``rad``); returns
    (no ``vp`` below 0 nor NaN, the shift of (xp, rp) from ``refs = (x_ref, rad_ref)``, or 0
    without refs)."""
    sh = refs is not None
    xr, rr = refs if sh else (x, rad)
    if threaded(x.shape[0], MIN_BUBBLES):
        ok, best = _pc2_predict_par(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr,
                                    mx, mv, sh, threads())
    else:
        ok, best = _pc2_predict(x, fx, fxo, vol, fv, fvo, rad, ha, hb, xp, vp, rp, xr, rr, mx,
                                mv, sh)
    return bool(ok), float(best)


@njit(cache=True)
def _correct_range(x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr, mx, mv,
                   sh, lo, hi):
    """Bubbles [lo, hi) of :func:`pc2_correct`: (max |xp - xc|, all finite, min vc (NaN
    left out), a vc NaN, max |rp - rc|, all finite, max shift)."""
    dim = x.shape[1]
    xf, xcf = x.reshape(-1), xc.reshape(-1)
    xerr = 0.0
    xfin = True
    vmin = math.inf
    vnan = False
    rerr = 0.0
    rfin = True
    best = 0.0
    for a in range(lo, hi, STRIP):
        e = min(hi, a + STRIP)
        if mx:
            er, fi = _trap_range(xf, fx.reshape(-1), fxp.reshape(-1), half_h, xp.reshape(-1),
                                 xcf, a * dim, e * dim)
            xerr = max(xerr, er)
            xfin = xfin and fi
            xs = xc
        else:
            xs = x
        if mv:
            vm, er, fi = _trapv_range(vol, fv, fvp, half_h, rp, vc, rc, dim, a, e)
            if vm < vmin:
                vmin = vm
            for i in range(np.uint64(a), np.uint64(e)):
                if vc[i] != vc[i]:
                    vnan = True
            rerr = max(rerr, er)
            rfin = rfin and fi
            rs = rc
        else:
            rs = rad
        if sh:
            best = max(best, _max_shift_range(xs, xr, rs, rr, a, e))
    return xerr, xfin, vmin, vnan, rerr, rfin, best


@njit(cache=True)
def _pc2_correct(x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr, mx, mv,
                 sh):
    return _correct_range(x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr,
                          mx, mv, sh, np.int64(0), x.shape[0])


@njit(parallel=True, cache=True)
def _pc2_correct_par(x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr, mx,
                     mv, sh, k):
    n = x.shape[0]
    nb = max(1, min(n, k))  # one share per thread
    xerrs = np.zeros(nb)
    xfins = np.ones(nb, np.bool_)
    vmins = np.zeros(nb)
    vnans = np.zeros(nb, np.bool_)
    rerrs = np.zeros(nb)
    rfins = np.ones(nb, np.bool_)
    part = np.zeros(nb)
    for b in prange(nb):
        xerrs[b], xfins[b], vmins[b], vnans[b], rerrs[b], rfins[b], part[b] = _correct_range(
            x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr, mx, mv, sh,
            b * n // nb, (b + 1) * n // nb)
    xerr = 0.0
    xfin = True
    vmin = math.inf
    vnan = False
    rerr = 0.0
    rfin = True
    best = 0.0
    for b in range(nb):
        xerr = max(xerr, xerrs[b])
        xfin = xfin and xfins[b]
        if vmins[b] < vmin:
            vmin = vmins[b]
        vnan = vnan or vnans[b]
        rerr = max(rerr, rerrs[b])
        rfin = rfin and rfins[b]
        if part[b] > best:
            best = part[b]
    return xerr, xfin, vmin, vnan, rerr, rfin, best


def pc2_correct(x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, refs, mx, mv):
    """The corrector of a pc2 step in one pass (:func:`trapezoid_correct` on the positions if
    they move, :func:`trapezoid_correct_volumes` on the volumes if they do); returns
    ``(position error, min vc, min vc as numpy gives it (NaN if one is), radius error,
    shift)``: the errors inf where a value is not finite, the shift that of the corrected
    state (the positions and radii that move, the others as given) from ``refs``, or 0."""
    sh = refs is not None
    xr, rr = refs if sh else (x, rad)
    args = (x, fx, fxp, vol, fv, fvp, rad, half_h, xp, rp, xc, vc, rc, xr, rr, mx, mv, sh)
    if threaded(x.shape[0], MIN_BUBBLES):
        xerr, xfin, vmin, vnan, rerr, rfin, best = _pc2_correct_par(*args, threads())
    else:
        xerr, xfin, vmin, vnan, rerr, rfin, best = _pc2_correct(*args)
    xerr = xerr if xfin and xerr < math.inf else math.inf
    rerr = rerr if rfin and rerr < math.inf else math.inf
    return float(xerr), float(vmin), (math.nan if vnan else float(vmin)), float(rerr), \
        float(best)


@njit(cache=True)
def _step_strip(x, f, h, rad, xr, rr, u, w, lo, hi, sh):
    """Bubbles [lo, hi) of :func:`_check_range`, one strip: w[i - lo] = 0.0 where every
    component of ``x_i + h f_i`` is finite, else NaN (v - v); with ``sh``, u[i - lo] its
    shift from (xr, rr), :func:`foamlab.engine.neighbors._bubble_shift` of the stepped
    position (the same values). The components written out and no reduction inside, so that
    the loops vectorise."""
    dim = x.shape[1]
    lo = np.uint64(lo)
    if dim == 2:
        for i in range(lo, np.uint64(hi)):  # unsigned: no wraparound
            v0 = x[i, 0] + h * f[i, 0]
            v1 = x[i, 1] + h * f[i, 1]
            w[i - lo] = (v0 - v0) + (v1 - v1)
            if sh:
                d0 = v0 - xr[i, 0]
                d1 = v1 - xr[i, 1]
                g = rad[i] - rr[i]
                u[i - lo] = math.sqrt(d0 * d0 + d1 * d1) + (g if g > 0.0 else 0.0)
    else:
        for i in range(lo, np.uint64(hi)):
            v0 = x[i, 0] + h * f[i, 0]
            v1 = x[i, 1] + h * f[i, 1]
            v2 = x[i, 2] + h * f[i, 2]
            w[i - lo] = (v0 - v0) + (v1 - v1) + (v2 - v2)
            if sh:
                d0 = v0 - xr[i, 0]
                d1 = v1 - xr[i, 1]
                d2 = v2 - xr[i, 2]
                g = rad[i] - rr[i]
                u[i - lo] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + (g if g > 0.0 else 0.0)


@njit(cache=True)
def _check_range(x, f, h, rad, xr, rr, sh, lo, hi):
    """Bubbles [lo, hi) of :func:`euler_check` (2D or 3D): (all finite, max shift). In
    strips of :data:`foamlab.engine.neighbors.SHIFT_STRIP` bubbles: :func:`_step_strip`
    (which vectorises), then the strip's "all finite" and maximum (measured 1.6-1.7x faster
    than one loop doing everything per bubble, 2D and 3D, N = 10^4 and 10^5; the same
    values)."""
    fin = True
    best = 0.0
    u = np.empty(SHIFT_STRIP)
    w = np.empty(SHIFT_STRIP)
    for a in range(np.uint64(lo), np.uint64(hi), np.uint64(SHIFT_STRIP)):
        b = min(np.uint64(hi), a + np.uint64(SHIFT_STRIP))
        _step_strip(x, f, h, rad, xr, rr, u, w, a, b, sh)
        wb = w.view(np.int64)
        nan = np.int64(0)
        for t in range(np.uint64(0), b - a):  # (on the bits: an integer "or", which vectorises)
            nan |= wb[t]  # +0.0 has no bit set; a NaN (a component not finite) has some
        if nan != 0:
            fin = False
        if sh:
            best = _strip_max(u, b - a, best)
    return fin, best


@njit(cache=True)
def _euler_check(x, f, h, rad, xr, rr, sh):
    return _check_range(x, f, h, rad, xr, rr, sh, np.int64(0), x.shape[0])


@njit(parallel=True, cache=True)
def _euler_check_par(x, f, h, rad, xr, rr, sh, k):
    n = x.shape[0]
    nb = max(1, min(n, k))  # one share per thread
    fins = np.ones(nb, np.bool_)
    part = np.zeros(nb)
    for b in prange(nb):
        fins[b], part[b] = _check_range(x, f, h, rad, xr, rr, sh, b * n // nb,
                                        (b + 1) * n // nb)
    return _all_and_max(fins, part)


def euler_check(x, f, h, rad, refs):
    """Before an euler step, in one pass that only reads: is ``x + h f`` finite everywhere,
    and its shift (with ``rad``) from ``refs = (x_ref, rad_ref)`` (0 without refs); the
    values :func:`axpy` then writes, so the shift is the stepped state's."""
    sh = refs is not None
    xr, rr = refs if sh else (x, rad)
    if threaded(x.shape[0], MIN_BUBBLES):
        fin, best = _euler_check_par(x, f, h, rad, xr, rr, sh, threads())
    else:
        fin, best = _euler_check(x, f, h, rad, xr, rr, sh)
    return bool(fin), float(best)


@njit(cache=True)
def _volume_check_range(vol, f, h, v_rm, lo, hi):
    has_nan = False
    finite = True
    vmin = math.inf
    cross = False
    for i in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        v = vol[i] + h * f[i]
        if v != v:
            has_nan = True
        elif not math.isfinite(v):
            finite = False
        if v < vmin:
            vmin = v
        if v < v_rm and vol[i] > v_rm:
            cross = True
    return has_nan, finite, vmin, cross


@njit(cache=True)
def _volume_check(vol, f, h, v_rm):
    return _volume_check_range(vol, f, h, v_rm, np.int64(0), vol.shape[0])


@njit(parallel=True, cache=True)
def _volume_check_par(vol, f, h, v_rm):
    n = vol.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    nans = np.zeros(nb, np.bool_)
    fins = np.ones(nb, np.bool_)
    mins = np.zeros(nb)
    crosses = np.zeros(nb, np.bool_)
    for b in prange(nb):
        nans[b], fins[b], mins[b], crosses[b] = _volume_check_range(
            vol, f, h, v_rm, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))
    vmin = math.inf
    for b in range(nb):
        if mins[b] < vmin:
            vmin = mins[b]
    return nans.any(), fins.all(), vmin, crosses.any()


def volume_check(vol, f, h, v_rm):
    """Before an euler step, in one pass that only reads, of ``v1 = vol + h f``: ``(has_nan,
    finite, vmin, cross)``: some v1 is NaN; none is infinite; the smallest of the others;
    some bubble goes from above ``v_rm`` to below it (never with ``v_rm = 0``)."""
    k = _volume_check_par if threaded(vol.shape[0], MIN_BUBBLES) else _volume_check
    has_nan, finite, vmin, cross = k(vol, f, h, v_rm)
    return bool(has_nan), bool(finite), float(vmin), bool(cross)


def _first_crossing(v0, v1, f0, f1, h, v_rm, quadratic: bool):
    """Fraction theta in (0, 1] of a step of size ``h`` at which the earliest bubble that goes
    from ``v0 > v_rm`` to ``v1 < v_rm`` reaches ``v_rm``, and the indices of the bubbles
    crossing then (within 1e-9 of that fraction); ``(1.0, empty)`` if none crosses.

    ``quadratic``: V(theta) = v0 + h f0 theta + h (f1 - f0) theta^2 / 2 (the trapezoid's
    polynomial: V(1) = v1); otherwise the straight line from v0 to v1."""
    cand = np.flatnonzero((v1 < v_rm) & (v0 > v_rm))
    if cand.size == 0:
        return 1.0, cand
    c = v0[cand] - v_rm  # > 0
    if quadratic:
        b = h * f0[cand]
        a = 0.5 * h * (f1[cand] - f0[cand])
        theta = np.empty(cand.size)
        for q in range(cand.size):
            theta[q] = _root_in_unit(a[q], b[q], c[q], v1[cand[q]] - v_rm)
    else:
        theta = c / (c - (v1[cand] - v_rm))
    theta = np.clip(theta, 0.0, 1.0)
    first = float(theta.min())
    return first, cand[theta <= first + 1e-9]


def _root_in_unit(a: float, b: float, c: float, g1: float) -> float:
    """The root in (0, 1) of g(s) = a s^2 + b s + c, with g(0) = c > 0 > g(1) = g1 (exactly
    one root there); bisection safeguards the closed form against round-off."""
    disc = b * b - 4.0 * a * c
    if abs(a) > 1e-14 * (abs(b) + abs(c)) and disc >= 0.0:
        q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
        for r in ((q / a) if a != 0.0 else math.nan, (c / q) if q != 0.0 else math.nan):
            if 0.0 <= r <= 1.0:
                return r
    elif b != 0.0 and 0.0 <= -c / b <= 1.0:
        return -c / b
    lo, hi = 0.0, 1.0  # bisection on the sign change (round-off cases only)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if (a * mid + b) * mid + c > 0.0:
            lo = mid
        else:
            hi = mid
    return hi


@njit(cache=True)
def _finite_range(a, xf, yf, lo, hi):
    for k in range(np.uint64(lo), np.uint64(hi)):  # unsigned: no wraparound
        if not math.isfinite(yf[k] + a * xf[k]):
            return False
    return True


@njit(cache=True)
def _axpy_finite(a, x, y):
    return _finite_range(a, x.reshape(-1), y.reshape(-1), np.int64(0), x.size)


@njit(parallel=True, cache=True)
def _axpy_finite_par(a, x, y):
    xf = x.reshape(-1)
    yf = y.reshape(-1)
    n = xf.shape[0]
    nb = (n + BUBBLE_BLOCK - 1) // BUBBLE_BLOCK
    ok = np.ones(nb, np.bool_)
    for b in prange(nb):
        ok[b] = _finite_range(a, xf, yf, b * BUBBLE_BLOCK, min(n, (b + 1) * BUBBLE_BLOCK))
    return ok.all()


def axpy_finite(a, x, y):
    """Would ``y + a * x`` be finite everywhere? (reads only; any shape, C-contiguous)"""
    return bool((_axpy_finite_par if threaded(x.size, MIN_VALUES) else _axpy_finite)(a, x, y))


def _shift_refs(dyn: StageDynamics, state: State):
    """``(version, x_ref, rad_ref)`` of the pair list the dynamics tests (a fused loop then
    computes the new state's shift against them), or None."""
    return dyn.pairs.shift_reference(state.n) if dyn.needs_pairs else None


class StepStats:
    """Counts of accepted and rejected steps and the extreme accepted step sizes."""

    def __init__(self):
        self.accepted = 0
        self.rejected = 0
        self.dt_smallest = math.inf
        self.dt_largest = 0.0

    def accept(self, h: float, clipped: bool) -> None:
        h = float(h)
        self.accepted += 1
        if not clipped:
            self.dt_smallest = min(self.dt_smallest, h)
        self.dt_largest = max(self.dt_largest, h)

    def as_dict(self) -> dict:
        return {
            "accepted": self.accepted,
            "rejected": self.rejected,
            "dt_smallest": None if math.isinf(self.dt_smallest) else float(self.dt_smallest),
            "dt_largest": float(self.dt_largest) if self.accepted else None,
        }

    def to_array(self) -> np.ndarray:
        return np.array([self.accepted, self.rejected, self.dt_smallest, self.dt_largest])

    def load_array(self, a: np.ndarray) -> None:
        self.accepted, self.rejected = int(a[0]), int(a[1])
        self.dt_smallest, self.dt_largest = float(a[2]), float(a[3])


class Integrator:
    """Shared bookkeeping: f_n of the current state, work arrays, statistics."""

    method = ""

    def __init__(self, r_in: float):
        self.r_in = r_in
        self.stats = StepStats()
        self.fx = None  # dx/dt at the current state
        self.fv = None  # dV/dt at the current state
        self.energy = 0.0  # elastic energy of the current state (if an effect computes it)
        self.landed = None  # ids of bubbles the last step landed on their removal volume

    def take_landed(self):
        """Ids of the bubbles whose removal volume the last step ended on (to be removed
        now, whatever their radius after round-off), or None; cleared by the call."""
        out, self.landed = self.landed, None
        return out

    def reset(self) -> None:
        self.fx = None
        self.fv = None

    def use_stage(self, k: int) -> None:
        """The run enters stage ``k`` (one integrator for all stages: nothing to do)."""

    def settle(self, dyn: StageDynamics, state: State) -> None:
        """After a removal: forget the history (the quasistatic integrator re-equilibrates)."""
        self.reset()

    def summary_extra(self) -> dict:
        """Method-specific entries of the run summary's ``integrator`` (none here)."""
        return {}

    def _ensure_current(self, dyn: StageDynamics, state: State) -> None:
        """Evaluate f at the (accepted) current state if not known."""
        if self.fx is not None and self.fx.shape == state.x.shape:
            return
        self.reset()
        self.fx = np.zeros_like(state.x)
        self.fv = np.zeros_like(state.vol)
        self._prepare(state)
        self._refresh(dyn, state)

    def _refresh(self, dyn: StageDynamics, state: State, shift=None) -> None:
        """f_n of a newly accepted state, after the dynamics' housekeeping (``shift``: the
        state's shift from the pair list's build, where the step's last pass computed it)."""
        change = dyn.upkeep(state, shift)
        if change is not None:
            if change.stale_history:
                self._reorder_history(None)
            if change.perm is not None:
                self.fx = np.ascontiguousarray(self.fx[change.perm])
                self.fv = self.fv[change.perm]
                self._reorder_history(change.perm)
        ev = dyn.evaluate(state.t, state.x, state.rad, state.box, state.tilt, self.fx, self.fv,
                          check_pairs=False)
        self.energy = ev.energy

    def _prepare(self, state: State) -> None:
        pass

    def _reorder_history(self, perm: np.ndarray | None) -> None:
        """Permute the rates of earlier states (or, with ``perm=None``, forget them)."""

    def state_dict(self) -> dict:
        d = {"int_stats": self.stats.to_array(), "int_energy": np.array([self.energy])}
        if self.fx is not None:
            d["int_fx"], d["int_fv"] = self.fx, self.fv
        return d

    def load_state_dict(self, d: dict, state: State) -> None:
        self.stats.load_array(d["int_stats"])
        self.energy = float(d["int_energy"][0])
        if "int_fx" in d:
            self.fx, self.fv = np.array(d["int_fx"]), np.array(d["int_fv"])
            self._prepare(state)


class Euler(Integrator):
    """Fixed-step forward Euler: y_{n+1} = y_n + dt f(t_n, y_n)."""

    method = "euler"

    def __init__(self, r_in: float, dt: float):
        super().__init__(r_in)
        self.dt = float(dt)

    def step(self, dyn: StageDynamics, state: State, t_limit: float = math.inf,
             r_remove: float = 0.0) -> float:
        """Advance one step (shortened to land on ``t_limit``, or on a bubble's removal
        volume when ``r_remove > 0``: module docstring); returns the step taken."""
        self._ensure_current(dyn, state)
        self.landed = None
        h = min(self.dt, t_limit - state.t)
        clipped = h < self.dt
        if not clipped and not math.isfinite(state.t + h):
            raise UnstableStep(f"euler step dt={h:g} takes the time t={state.t:.6g} beyond the "
                               "largest number; the step is far too large: use a smaller "
                               "integrator.dt or pc2")
        if not clipped and state.t + h == state.t:
            raise StepSizeFloor(f"euler step dt={h:g} is below the resolution of the time "
                                f"t={state.t:.6g} (t + dt == t): the run would not advance; "
                                "use a larger integrator.dt")
        mx, mv = dyn.moves_positions, dyn.moves_volumes
        h_full = h
        if mx:
            # x + h f checked for finite values before the state is touched, in one pass
            # with (positions alone moving) the stepped state's shift from the pair list's
            # build; the update itself is then written in place
            refs = None if mv else _shift_refs(dyn, state)
            finite, shift = euler_check(state.x, self.fx, h, state.rad,
                                        None if refs is None else refs[1:])
            version = None if refs is None else refs[0]
            refs = None  # the list's reference arrays: a rebuild must be able to free them
            if not finite:
                raise UnstableStep(
                    f"euler step dt={h:g} drives bubble positions to non-finite values at "
                    f"t={state.t:.6g}: the step is far too large, beyond the stability limit "
                    "(of order mu0/sigma0, the contact relaxation time); use a smaller "
                    "integrator.dt or pc2")
        if mv and state.n:
            # v1 = vol + h fv checked in one pass (a NaN first, as numpy's min would give it)
            v_rm = volume_prefactor(state.dim) * r_remove ** state.dim if r_remove > 0.0 \
                else 0.0
            has_nan, finite, vmin, cross = volume_check(state.vol, self.fv, h, v_rm)
            if not has_nan and vmin < 0.0:
                raise UnstableStep(
                    f"euler step dt={h:g} drives a gas volume negative at t={state.t:.6g} (a "
                    f"bubble would vanish within one step); use a smaller integrator.dt or pc2"
                )
            if has_nan or not finite:
                raise UnstableStep(
                    f"euler step dt={h:g} drives gas volumes to non-finite values at "
                    f"t={state.t:.6g}: the step is far too large; use a smaller integrator.dt "
                    "or pc2")
            if cross:
                v1 = state.vol + h * self.fv
                theta, ids = _first_crossing(state.vol, v1, self.fv, self.fv, h, v_rm, False)
                if ids.size and theta < 1.0:
                    h, clipped = h * theta, True
                    t_limit = state.t + h
                if ids.size:
                    self.landed = state.ids[ids].copy()
        hint = None
        if mx:
            axpy(h, self.fx, state.x)
            if h == h_full and version is not None:  # (not shortened onto a removal)
                hint = (version, shift)
        if mv:
            axpy(h, self.fv, state.vol)
            radii_from_volumes(state.vol, state.dim, state.rad)
        state.t = state.t + h if not clipped else t_limit
        self.stats.accept(h, clipped)
        self._refresh(dyn, state, hint)
        return h


class PC2(Integrator):
    """Adaptive AB2 predictor / trapezoidal corrector (PECE), error in units of <R_in>."""

    method = "pc2"

    def __init__(self, r_in: float, *, tol: float, dt_initial: float, dt_min: float,
                 dt_max: float):
        super().__init__(r_in)
        self.tol = float(tol)
        self.h = float(dt_initial)
        self.h_prev = 0.0
        self.dt_min = float(dt_min)
        self.dt_max = float(dt_max)
        self.fx_prev = None
        self.fv_prev = None

    def reset(self) -> None:
        super().reset()
        self.fx_prev = None
        self.fv_prev = None

    def _growth(self, err: float) -> float:
        """Step factor after an accepted step, 0.9 (tol/err)^(1/3) clipped to [0.2, 2].

        (A PI controller, Hairer & Wanner II IV.2, was measured on a 1000-bubble coarsening
        run: 30% fewer rejections but 18% more step attempts, so the plain controller stays.)
        """
        if err == 0.0:
            return 2.0
        return min(2.0, max(0.2, 0.9 * (self.tol / err) ** (1 / 3)))

    def _prepare(self, state: State) -> None:
        self._hint_c = None  # (version, shift) of the last corrected state (:meth:`_attempt`)
        self._vmin_c = math.nan  # its smallest volume, as numpy's min gives it
        self._xp = np.empty_like(state.x)
        self._vp = np.empty_like(state.vol)
        self._rp = np.empty_like(state.rad)
        self._fxp = np.zeros_like(state.x)
        self._fvp = np.zeros_like(state.vol)
        self._xc = np.empty_like(state.x)
        self._vc = np.empty_like(state.vol)
        self._rc = np.empty_like(state.rad)

    def _attempt(self, dyn: StageDynamics, state: State, h: float) -> float:
        """Predict and correct a step of size ``h`` into the work arrays; returns its error in
        units of <R_in> (inf when a volume would turn negative)."""
        mx, mv = dyn.moves_positions, dyn.moves_volumes
        x, vol, rad = state.x, state.vol, state.rad
        xp, vp, rp, xc, vc, rc = self._xp, self._vp, self._rp, self._xc, self._vc, self._rc
        if self.fx_prev is not None:
            r = h / self.h_prev
            a, b = 1.0 + 0.5 * r, -0.5 * r
        else:
            a, b = 1.0, 0.0
        # predictor (AB2; Euler on the first step of a history), in one pass with the shift
        # of the prediction from the pair list's build (the list's skin test)
        fxo = self.fx_prev if b != 0.0 else self.fx
        fvo = self.fv_prev if b != 0.0 else self.fv
        refs = _shift_refs(dyn, state)
        ok, shift = pc2_predict(x, self.fx, fxo, vol, self.fv, fvo, rad, h * a, h * b, xp, vp,
                                rp, None if refs is None else refs[1:], mx, mv)
        hint = None if refs is None else (refs[0], shift)
        refs = None  # the list's reference arrays: a rebuild below must be able to free them
        self._hint_c = None
        if mv and vp.size and not ok:
            # a predicted volume is negative (or not finite): shrink the step without
            # evaluating a state with vanished bubbles (two radii of 0 give s = 0)
            return math.inf
        try:
            dyn.evaluate(state.t + h, xp, rp, state.box, state.tilt, self._fxp, self._fvp,
                         shift=hint)
        except StateOutOfRange:  # a prediction the pair list cannot hold: shrink
            self._fxp[:] = 0.0
            self._fvp[:] = 0.0
            return math.inf
        # corrector (trapezoid) and the error estimate |predicted - corrected|, in one pass
        # with the corrected state's shift (the next skin test, in :meth:`_refresh`)
        refs = _shift_refs(dyn, state)
        xerr, vmin, self._vmin_c, rerr, shift = pc2_correct(
            x, self.fx, self._fxp, vol, self.fv, self._fvp, rad, 0.5 * h, xp, rp, xc, vc, rc,
            None if refs is None else refs[1:], mx, mv)
        self._hint_c = None if refs is None else (refs[0], shift)
        err = xerr if mx else 0.0
        if mv:
            # a volume that would turn negative: shrink the step
            err = math.inf if vmin < 0.0 else max(err, rerr)
        err /= self.r_in
        return math.inf if math.isnan(err) else err  # non-finite: the worst error

    def _land(self, dyn: StageDynamics, state: State, h: float, err: float, v_rm: float):
        """After an accepted attempt of size ``h``: if it takes a bubble below ``v_rm``, retake
        it ending at the (first) crossing. Returns ``(h, err, landed ids or None)`` of the
        step to accept (the work arrays hold it)."""
        vol, vc = state.vol, self._vc
        if not vc.size or self._vmin_c >= v_rm:  # (NaN if a corrected volume is)
            return h, err, None
        theta, idx = _first_crossing(vol, vc, self.fv, self._fvp, h, v_rm, True)
        if not idx.size:
            return h, err, None  # only bubbles already below v_rm (removed at the step's end)
        ids = state.ids[idx].copy()
        if theta >= 1.0 - 1e-12:
            return h, err, ids
        keep = [a.copy() for a in (self._xc, self._vc, self._rc, self._fxp, self._fvp)]
        kept = self._hint_c, self._vmin_c
        h_land = max(h * theta, 1e-12 * h)
        err_land = self._attempt(dyn, state, h_land)
        if err_land <= self.tol:
            return h_land, err_land, ids
        # the shorter step failed its test (round-off, a history ratio far from 1): keep the
        # step already accepted, its crossing bubbles are removed at its end
        self.stats.rejected += 1
        for dst, src in zip((self._xc, self._vc, self._rc, self._fxp, self._fvp), keep,
                            strict=True):
            dst[:] = src
        # (the kept shift is stale if the shorter attempt rebuilt the list: its version says)
        self._hint_c, self._vmin_c = kept
        return h, err, None

    def step(self, dyn: StageDynamics, state: State, t_limit: float = math.inf,
             r_remove: float = 0.0) -> float:
        """Advance one accepted step (shortened to land on ``t_limit``, or on a bubble's
        removal volume when ``r_remove > 0``: module docstring); returns its size."""
        self._ensure_current(dyn, state)
        self.landed = None
        mx, mv = dyn.moves_positions, dyn.moves_volumes
        x, vol, rad = state.x, state.vol, state.rad
        xc, vc, rc = self._xc, self._vc, self._rc
        while True:
            h = min(self.h, self.dt_max)
            clipped = False
            if state.t + h >= t_limit:
                h = t_limit - state.t
                clipped = True
            if not clipped and state.t + h == state.t:
                raise StepSizeFloor(
                    f"pc2 step {h:g} is below the resolution of the time t={state.t:.6g} "
                    "(t + dt == t): the run would not advance; raise integrator.dt_max or "
                    "integrator.dt_min, or loosen integrator.tol")
            err = self._attempt(dyn, state, h)
            if err <= self.tol:
                break
            self.stats.rejected += 1
            factor = 0.2 if math.isinf(err) else max(0.2, 0.9 * (self.tol / err) ** (1 / 3))
            self.h = h * factor
            if self.h < self.dt_min:
                raise StepSizeFloor(
                    f"pc2 step size fell below dt_min={self.dt_min:g} at t={state.t:.6g} "
                    f"(error {err:.3g} > tol {self.tol:g}); loosen integrator.tol, lower "
                    f"integrator.dt_min, or use a smaller epsilon"
                )
        landed = None
        if mv and r_remove > 0.0:
            v_rm = volume_prefactor(state.dim) * r_remove ** state.dim
            h_full = h
            h, err, landed = self._land(dyn, state, h, err, v_rm)
            if h < h_full:
                self.stats.rejected += 1  # the full attempt was thrown away
                clipped = False
            self.landed = landed
        shortened = landed is not None and h < min(self.h, self.dt_max)
        # accept: the corrected arrays become the state and the state's arrays the next
        # attempt's work arrays (a swap, not a copy: the same values, one pass less over x,
        # V and R per step; nothing keeps a reference to the state's arrays across a step)
        if mx:
            state.x, self._xc = xc, x
        if mv:
            state.vol, self._vc = vc, vol
            state.rad, self._rc = rc, rad
        state.t = t_limit if clipped else state.t + h
        self.stats.accept(h, clipped or shortened)
        self.h_prev = h
        # f_n becomes f_{n-1}; its buffer (or a new one) receives f_{n+1}
        spare_x = self.fx_prev if self.fx_prev is not None else np.zeros_like(x)
        spare_v = self.fv_prev if self.fv_prev is not None else np.zeros_like(vol)
        self.fx_prev, self.fv_prev = self.fx, self.fv
        self.fx, self.fv = spare_x, spare_v
        self._refresh(dyn, state, self._hint_c)
        if not (clipped or shortened):
            self.h = h * self._growth(err)
        return h

    def _reorder_history(self, perm: np.ndarray | None) -> None:
        """Permute the stored f_{n-1} (or, with ``perm=None``, forget it)."""
        if perm is None:
            self.fx_prev = self.fv_prev = None
        elif self.fx_prev is not None:
            self.fx_prev = np.ascontiguousarray(self.fx_prev[perm])
            self.fv_prev = self.fv_prev[perm]

    def state_dict(self) -> dict:
        d = super().state_dict()
        d["pc2_scalars"] = np.array([self.h, self.h_prev])
        if self.fx_prev is not None:
            d["pc2_fx_prev"] = self.fx_prev
            d["pc2_fv_prev"] = self.fv_prev
        return d

    def load_state_dict(self, d: dict, state: State) -> None:
        super().load_state_dict(d, state)
        self.h, self.h_prev = (float(v) for v in d["pc2_scalars"])
        if "pc2_fx_prev" in d:
            self.fx_prev = np.array(d["pc2_fx_prev"])
            self.fv_prev = np.array(d["pc2_fv_prev"])




def stage_methods(scene) -> list[str]:
    """The integration method of each stage: the stage's own ``integrator.method`` if given,
    else the scene's; under a scene-wide ``"quasistatic"`` a stage without gas exchange (a
    compression, a relaxation) runs ``"pc2"`` with the scene's pc2 parameters."""
    from .effects import REGISTRY

    out = []
    for st in scene.stages:
        own = getattr(st, "integrator", None)
        if own is not None and own.method is not None:
            out.append(own.method)
        elif scene.integrator.method == "quasistatic":
            gas = any(REGISTRY[e].exchanges_gas for e in st.effects)
            out.append("quasistatic" if gas else "pc2")
        else:
            out.append(scene.integrator.method)
    return out


class Staged:
    """Integrators chosen per stage (:func:`stage_methods`), one per method, sharing one
    :class:`StepStats`; :meth:`use_stage` selects the running stage's. Checkpoints hold
    every member's state (a pc2 step size carries over a quasistatic stage)."""

    def __init__(self, members: dict[str, Integrator], methods: list[str], method: str):
        self.members = members
        self.names = list(members)
        self.methods = methods
        self.method = method
        self.stats = StepStats()
        for m in members.values():
            m.stats = self.stats
        self.active = members[methods[0]] if methods else next(iter(members.values()))

    def use_stage(self, k: int) -> None:
        self.active = self.members[self.methods[k]]

    @property
    def energy(self) -> float:
        return self.active.energy

    def take_landed(self):
        return self.active.take_landed()

    def reset(self) -> None:
        self.active.reset()

    def settle(self, dyn, state) -> None:
        self.active.settle(dyn, state)

    def step(self, dyn, state, t_limit=math.inf, r_remove=0.0) -> float:
        return self.active.step(dyn, state, t_limit, r_remove=r_remove)

    def summary_extra(self) -> dict:
        out = {"stage_methods": list(self.methods)}
        for m in self.members.values():
            out.update(m.summary_extra())
        return out

    def state_dict(self) -> dict:
        d = {"int_stats": self.stats.to_array()}
        for j, name in enumerate(self.names):
            for key, val in self.members[name].state_dict().items():
                d[f"staged{j}__{key}"] = val
        return d

    def load_state_dict(self, d: dict, state: State) -> None:
        for j, name in enumerate(self.names):
            prefix = f"staged{j}__"
            sub = {k[len(prefix):]: v for k, v in d.items() if k.startswith(prefix)}
            self.members[name].load_state_dict(sub, state)
        self.stats.load_array(d["int_stats"])


def make_integrator(cfg, r_in: float, scene=None, pairs=None):
    """From the scene's validated ``integrator`` model (its fields, its defaults); with the
    ``scene`` (and the run's pair list), per-stage methods (:func:`stage_methods`)."""
    methods = stage_methods(scene) if scene is not None else [cfg.method]
    wanted = list(dict.fromkeys(methods)) or [cfg.method if cfg.method != "quasistatic"
                                              else "pc2"]
    members = {}
    for name in wanted:
        if name == "euler":
            members[name] = Euler(r_in, cfg.dt)
        elif name == "quasistatic":
            from .quasistatic import Quasistatic

            members[name] = Quasistatic(r_in, pairs=pairs, f0=scene.physics.sigma0 * r_in,
                                        epsilon=scene.physics.epsilon, cfg=cfg.quasistatic)
        else:
            members[name] = PC2(r_in, tol=cfg.tol, dt_initial=cfg.dt_initial,
                                dt_min=cfg.dt_min, dt_max=cfg.dt_max)
    if len(members) == 1:
        return next(iter(members.values()))
    return Staged(members, methods, cfg.method)
