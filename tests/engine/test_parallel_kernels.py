"""The threaded kernels give the serial kernels' bits: pair list, pair geometry, forces and
energy, film and bulk gas rates, contact statistics and the integrators' fused loops, on
foams with more pairs than one reduction block (so the fixed-block sums are exercised), on
however many threads numba has here."""

import numba
import numpy as np
import pytest

from foamlab.engine import integrators as it
from foamlab.engine import neighbors as nb
from foamlab.engine import observables as ob
from foamlab.engine.effects import elastic as el
from foamlab.engine.effects import gas_bulk as gb
from foamlab.engine.effects import gas_film as gf
from foamlab.engine.geometry import _radii_from_volumes, _radii_from_volumes_par
from foamlab.engine.parallel import PAIR_BLOCK, n_blocks, use_threads

from .helpers import random_foam


@pytest.fixture(autouse=True)
def small_minima(monkeypatch):
    """Foams of test size take the threaded kernels (the engine's minima are set for speed;
    the kernels are what is tested here)."""
    from foamlab.engine import geometry as ge

    for mod in (el, gf, gb, nb, ob, it, ge):
        for name, v in (("MIN_PAIRS", 8000), ("MIN_BUBBLES", 8000), ("MIN_VALUES", 30000)):
            if hasattr(mod, name):
                monkeypatch.setattr(mod, name, v)


def foam(dim, n, seed=4, tilt=0.0):
    return random_foam(dim, n, seed=seed, skin=0.3, tilt=tilt)


def same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b)) and \
        np.asarray(a).tobytes() == np.asarray(b).tobytes()


@pytest.fixture(scope="module", params=[(2, 18000, 0.0), (3, 8000, 0.0), (2, 18000, 0.2)],
                ids=["2d", "3d", "2d-sheared"])
def system(request):
    dim, n, tilt = request.param
    x, rad, box, pl = foam(dim, n, tilt=tilt)
    assert n_blocks(pl.n_pairs, PAIR_BLOCK) >= 2
    return dim, x, rad, box, tilt, pl


def test_pair_list_build(system):
    dim, x, rad, box, tilt, pl = system
    xw = x.copy()
    ser = nb.PairList(pl.skin)
    with use_threads(1):
        ser.build(xw.copy(), rad, box, tilt, wrap=True)
    par = nb.PairList(pl.skin)
    with use_threads(numba.config.NUMBA_NUM_THREADS):
        par.build(xw.copy(), rad, box, tilt, wrap=True)
    for a, b in ((ser.pi, par.pi), (ser.pj, par.pj), (ser.m, par.m)):
        assert same(a, b)
    # the list is the brute-force one
    pairs, _ = nb.contact_pairs(x, rad, box, tilt) if dim == 2 and tilt == 0.0 else (None, None)
    if pairs is not None:
        d = nb.pair_vectors(x, ser.pi, ser.pj, ser.m, box, tilt)
        touching = np.sqrt((d**2).sum(1)) < rad[ser.pi] + rad[ser.pj]
        assert touching.sum() == len(pairs)


def test_pair_list_build_unwrapped(system):
    """Positions outside the primary cell (some bubbles moved by whole boxes, as between
    builds): the threaded wrap, fractional coordinates, image counts and image shifts give
    the serial build's list byte for byte, and its vectors are the pairs' true separations."""
    dim, x, rad, box, tilt, pl = system
    rng = np.random.default_rng(7)
    shifts = rng.integers(-2, 3, size=x.shape)
    h = nb.box_matrix(box, tilt)
    xu = x + shifts @ h.T
    lists = []
    for k in (1, numba.config.NUMBA_NUM_THREADS):
        p = nb.PairList(pl.skin)
        with use_threads(k):
            p.build(xu.copy(), rad, box, tilt)
        lists.append(p)
    ser, par = lists
    for a, b in ((ser.pi, par.pi), (ser.pj, par.pj), (ser.m, par.m)):
        assert same(a, b)
    assert np.abs(ser.m).max() >= 2  # the images were shifted
    # x_j - x_i + H m from the unwrapped positions is the wrapped list's minimum image
    ref = nb.PairList(pl.skin)
    ref.build(nb.wrap_positions(xu, box, tilt), rad, box, tilt)
    d_u = nb.pair_vectors(xu, ser.pi, ser.pj, ser.m, box, tilt)
    d_w = nb.pair_vectors(nb.wrap_positions(xu, box, tilt), ref.pi, ref.pj, ref.m, box, tilt)
    assert same(ser.pi, ref.pi) and same(ser.pj, ref.pj)
    np.testing.assert_allclose(d_u, d_w, rtol=0, atol=1e-9 * float(np.max(box)))


@pytest.mark.parametrize("what", ["positions", "radii"])
def test_threaded_build_refuses_a_non_finite_state(system, what):
    """The threaded build's finite test (in its wrap pass) raises as the serial check does,
    naming what is not finite, and leaves the list it had."""
    from foamlab.engine.errors import NonFiniteState

    dim, x, rad, box, tilt, pl = system
    p = nb.PairList(pl.skin)
    with use_threads(numba.config.NUMBA_NUM_THREADS):
        p.build(x.copy(), rad, box, tilt)
        before = p.pi.copy(), p.version
        xb, rb = x.copy(), rad.copy()
        if what == "positions":
            xb[len(x) // 2, dim - 1] = np.nan
        else:
            rb[-1] = -1.0
        with pytest.raises(NonFiniteState, match=f"non-finite \\({what}\\)"):
            p.build(xb, rb, box, tilt)
    assert same(p.pi, before[0]) and p.version == before[1]


def test_forces_rates_statistics(system):
    dim, x, rad, box, tilt, pl = system
    p = pl.n_pairs
    r, d, s = (np.empty((p, dim)), np.empty(p), np.empty(p))
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, tilt, r, d, s)
    r2, d2, s2 = (np.empty((p, dim)), np.empty(p), np.empty(p))
    nb._pair_geometry_par(x, rad, pl.pi, pl.pj, pl.m, box, tilt, r2, d2, s2)
    assert same(r, r2) and same(d, d2) and same(s, s2)
    # forces: the serial scatter and the owner-block scatter
    f_ser = np.zeros_like(x)
    e_ser = el.scaled_elastic_forces(r, d, s, pl.pi, pl.pj, 1.3, 2.0, f_ser)
    with use_threads(numba.config.NUMBA_NUM_THREADS):
        f_par = np.zeros_like(x)
        e_par = el.elastic_forces_auto(r, d, s, pl, 1.3, 2.0, f_par)
        assert same(f_ser, f_par)
        assert e_ser == e_par
        # gas: film rates and free surfaces
        dv1, dv2 = np.zeros(len(rad)), np.zeros(len(rad))
        gf.film_rates(d, s, pl.pi, pl.pj, rad, 0.7, dim, dv1)
        gf.film_rates_auto(d, s, pl, rad, 0.7, dim, dv2)
        assert same(dv1, dv2) and np.abs(dv1).max() > 0
        a1, a2 = np.empty(len(rad)), np.empty(len(rad))
        gb.free_surface(d, pl.pi, pl.pj, rad, dim, a1)
        gb.free_surface_auto(d, pl, rad, dim, a2)
        assert same(a1, a2)
        b1, b2 = dv1.copy(), dv1.copy()
        gb.bulk_rates(rad, a1, 0.4, b1)
        gb._bulk_rates_par(rad, a1, 0.4, b2)
        assert same(b1, b2)
        st1 = ob.contact_statistics(r, d, s, pl.pi, pl.pj, rad, 1.3)
        st2 = ob._contact_statistics_par(r, d, s, pl.pi, pl.pj, rad, 1.3)
        for u, v in zip(st1, st2, strict=True):
            assert same(u, v)
    # the block sums: one block is the plain running sum (the serial code before blocks)
    one = el.scaled_elastic_forces(r[:1000], d[:1000], s[:1000], pl.pi[:1000], pl.pj[:1000],
                                   1.3, 2.0, np.zeros_like(x))
    run = 0.0
    for q in range(1000):
        xi = max(1.0 - d[q] / s[q], 0.0)
        run += 0.5 * 1.3 * s[q] * xi * xi
    assert one == run


def test_integrator_loops_and_shift():
    rng = np.random.default_rng(9)
    n = 70_000
    y, f, fo, yp = (rng.normal(size=(n, 3)) for _ in range(4))
    vol, fv, fvp, rp = rng.random(n) + 0.1, rng.normal(size=n), rng.normal(size=n), \
        rng.random(n)
    o1, o2 = np.empty_like(y), np.empty_like(y)
    it._ab2_predict(y, f, fo, 0.3, -0.1, o1)
    it._ab2_predict_par(y, f, fo, 0.3, -0.1, o2)
    assert same(o1, o2)
    e1 = it._trapezoid_correct(y, f, fo, 0.05, yp, o1)
    e2 = it._trapezoid_correct_par(y, f, fo, 0.05, yp, o2)
    assert e1 == e2 and same(o1, o2)
    v1, v2, r1, r2 = (np.empty(n) for _ in range(4))
    for dim in (2, 3):
        a = it._trapezoid_correct_volumes(vol, fv, fvp, 0.01, rp, v1, r1, dim)
        b = it._trapezoid_correct_volumes_par(vol, fv, fvp, 0.01, rp, v2, r2, dim)
        assert a == b and same(v1, v2) and same(r1, r2)
        _radii_from_volumes(vol, dim, r1)
        _radii_from_volumes_par(vol, dim, r2)
        assert same(r1, r2)
    z1, z2 = y.copy(), y.copy()
    it._axpy(0.7, f, z1)
    it._axpy_par(0.7, f, z2)
    assert same(z1, z2)
    assert it._axpy_finite(0.7, f, y) and it._axpy_finite_par(0.7, f, y)
    f[n - 5, 1] = np.inf
    assert not it._axpy_finite(0.7, f, y) and not it._axpy_finite_par(0.7, f, y)
    yp[n - 7, 2] = np.nan  # a NaN anywhere: the error is inf in both
    assert it._trapezoid_correct(y, f, fo, 0.05, yp, o1) == \
        it._trapezoid_correct_par(y, f, fo, 0.05, yp, o2) == np.inf
    rr = rng.random(n)
    assert nb._max_shift(y, yp * 0, rr, rr * 0.9) == nb._max_shift_par(y, yp * 0, rr, rr * 0.9)


def test_euler_volume_check_is_numpys_and_the_threaded_one():
    """The euler step's one-pass volume check against numpy on the stepped volumes
    (smallest, finite, a crossing of the removal volume), serial and threaded alike."""
    rng = np.random.default_rng(4)
    n = 70_000
    vol, fv = rng.random(n) + 0.1, rng.normal(size=n)
    h, v_rm = 0.05, 0.12
    for case in ("plain", "negative", "inf", "nan"):
        f = fv.copy()
        if case == "negative":
            f[n - 3] = -1e3
        elif case == "inf":
            f[11] = np.inf
        elif case == "nan":
            f[n // 2] = np.nan
        v1 = vol + h * f
        want = (bool(np.isnan(v1).any()), bool(np.isfinite(v1[~np.isnan(v1)]).all()),
                float(np.nanmin(v1)), bool(((v1 < v_rm) & (vol > v_rm)).any()))
        assert it._volume_check(vol, f, h, v_rm) == want, case
        assert it._volume_check_par(vol, f, h, v_rm) == want, case
    # no bubble above the removal volume steps below it: no crossing
    assert not it._volume_check(vol, np.abs(fv), h, v_rm)[3]


def test_threaded_sums_add_onto_what_is_there(system):
    """The threaded sums (owner-block scatters) add each bubble's terms onto its current
    value and drop skipped pairs: on rates that already hold other effects' terms, with a coincident
    pair (pushed along +x) and pairs out of contact (no film flux), still the serial bits."""
    dim, x, rad, box, tilt, pl = system
    p = pl.n_pairs
    x = x.copy()
    i, j = int(pl.pi[p // 2]), int(pl.pj[p // 2])
    x[j] = x[i]  # a coincident pair, kept in the list (same image: m = 0 for it after build)
    pl2 = nb.PairList(pl.skin)
    pl2.build(x, rad, box, tilt, wrap=True)
    p = pl2.n_pairs
    r, d, s = (np.empty((p, dim)), np.empty(p), np.empty(p))
    nb.pair_geometry(x, rad, pl2.pi, pl2.pj, pl2.m, box, tilt, r, d, s)
    assert (d == 0.0).any() and (d >= s).any()
    rng = np.random.default_rng(3)
    f0 = rng.normal(size=x.shape)
    v0 = rng.normal(size=len(rad))
    f_ser, v_ser = f0.copy(), v0.copy()
    e_ser = el.scaled_elastic_forces(r, d, s, pl2.pi, pl2.pj, 1.3, 2.0, f_ser)
    gf.film_rates(d, s, pl2.pi, pl2.pj, rad, 0.7, dim, v_ser)
    with use_threads(numba.config.NUMBA_NUM_THREADS):
        f_par, v_par = f0.copy(), v0.copy()
        assert e_ser == el.elastic_forces_auto(r, d, s, pl2, 1.3, 2.0, f_par)
        gf.film_rates_auto(d, s, pl2, rad, 0.7, dim, v_par)
    assert same(f_ser, f_par) and same(v_ser, v_par)
    start, inc = pl2.incidence(len(rad))
    assert inc.dtype == np.int32 and start[-1] == 2 * p


def test_idle_threads_sleep_by_default():
    """Importing the engine sets OMP_WAIT_POLICY=PASSIVE unless the environment sets it or a
    spin count (a spinning OpenMP thread costs 12-23 ms a parallel region when the cores are
    shared)."""
    import os
    import subprocess
    import sys

    code = ("import os, foamlab.engine.parallel; "
            "print(os.environ.get('OMP_WAIT_POLICY', 'unset'))")
    for given, spin, want in ((None, None, "PASSIVE"), ("ACTIVE", None, "ACTIVE"),
                              (None, "20000", "unset")):  # a spin count is left to act
        env = {k: v for k, v in os.environ.items()
               if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
        if given:
            env["OMP_WAIT_POLICY"] = given
        if spin:
            env["GOMP_SPINCOUNT"] = spin
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True, timeout=120)
        assert out.stdout.strip() == want


@pytest.mark.parametrize("value,expect", [("123,456,789", "123 456 789"),
                                          ("", None), ("1,2", "error"), ("a,b,c", "error"),
                                          ("0,5,5", "error")])
def test_thread_minima_from_the_environment(value, expect):
    """FOAMLAB_THREAD_MINIMA sets the sizes from which threaded kernels run; a bad value is
    refused with a message naming the variable: a run does not start, the command line exits
    2 without a traceback."""
    import os
    import subprocess
    import sys

    from foamlab.engine import parallel

    env = dict(os.environ, FOAMLAB_THREAD_MINIMA=value)
    code = ("from foamlab.engine import parallel as p; "
            "print(p.MIN_PAIRS, p.MIN_BUBBLES, p.MIN_VALUES); p.use_threads(1)")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    if expect == "error":
        assert res.returncode != 0 and "ValueError: FOAMLAB_THREAD_MINIMA" in res.stderr
        cli = subprocess.run([sys.executable, "-m", "foamlab.cli", "presets"], env=env,
                             capture_output=True, text=True, timeout=120)
        assert cli.returncode == 2 and "Traceback" not in cli.stderr
        assert cli.stderr.startswith("foamlab: FOAMLAB_THREAD_MINIMA:")
    else:
        assert res.returncode == 0, res.stderr
        want = expect or " ".join(str(v) for v in parallel.DEFAULT_MINIMA)
        assert res.stdout.split() == want.split()


@pytest.mark.parametrize("env_layer", [None, "omp"])
def test_threaded_kernels_run_on_tbb_where_it_is_installed(env_layer):
    """The tbb package (a dependency on Linux x86_64) puts libtbb into <prefix>/lib, where
    numba's layer does not look by itself: the engine loads it, so the threaded kernels run
    on TBB; NUMBA_THREADING_LAYER=omp keeps OpenMP. The run's provenance names the layer."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np, numba; from foamlab.engine import parallel as p; "
            "from foamlab.engine import integrators as it; "
            "before = p.threading_layer(); "
            "it._axpy_par(1.0, np.ones(10), np.ones(10)); "
            "from foamlab.provenance import provenance; "
            "print(before, numba.threading_layer(), provenance()['threading_layer'], "
            "p.TBB_LIBRARY is not None)")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if env_layer:
        env["NUMBA_THREADING_LAYER"] = env_layer
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    before, layer, recorded, loaded = out.stdout.split()
    installed = sys.platform.startswith("linux") and any(
        os.path.exists(os.path.join(p, "lib", "libtbb.so.12"))
        for p in (sys.prefix, sys.base_prefix))
    want = "omp" if env_layer == "omp" or not installed else "tbb"
    assert layer == before == recorded == want
    assert loaded == str(installed and env_layer != "omp")


def test_zero_fills_every_value_on_threads_and_leaves_other_memory(monkeypatch):
    """``zero`` sets every value of a long array to +0.0 on threads (blocks that do not
    divide the size), a short or non-contiguous one through numpy, and nothing beside it."""
    from foamlab.engine import parallel as pa

    monkeypatch.setattr(pa, "MIN_VALUES", 1000)
    calls = []
    real = pa._zero_par
    monkeypatch.setattr(pa, "_zero_par", lambda af: calls.append(af.size) or real(af))
    n = 3 * pa.BUBBLE_BLOCK + 17
    base = np.full((n + 2, 3), -2.5)
    with use_threads(2):
        a = base[1:-1]  # contiguous rows inside a larger block
        pa.zero(a)
        assert calls == [3 * n]
        assert a.tobytes() == np.zeros((n, 3)).tobytes()  # +0.0 everywhere, no -0.0
        assert (base[0] == -2.5).all() and (base[-1] == -2.5).all()
        strided = np.full((n, 4), 7.0)[:, :3]  # not contiguous: numpy fills it in place
        pa.zero(strided)
        assert calls == [3 * n] and (strided == 0.0).all()
        short = np.ones(999)
        pa.zero(short)
        assert calls == [3 * n] and (short == 0.0).all()
    one = np.ones((n, 2))
    with use_threads(1):
        pa.zero(one)  # one thread: numpy
    assert calls == [3 * n] and (one == 0.0).all()


def test_threaded_counting_sort_is_the_serial_one(rng):
    """The counting sort of bubbles into cells on threads (ranges counting a cell each, a
    range's bubbles after the earlier ranges' in each cell) gives the serial starts and
    order: empty cells, one crowded cell, ranges that do not divide the bubbles."""
    for ntot, n in ((50, 1000), (7, 5003), (3000, 2000), (1, 300)):
        cell_of = rng.integers(0, ntot, n).astype(np.int64)
        if ntot > 7:
            cell_of[rng.random(n) < 0.3] = ntot // 2  # a crowded cell
        want = nb._counting_sort(cell_of, ntot)
        assert np.array_equal(np.sort(want[1]), np.arange(n))
        for parts in (1, 2, 3, 8):
            got = nb._counting_sort_par(cell_of, ntot, parts)
            assert same(got[0], want[0]) and same(got[1], want[1]), (ntot, n, parts)


def test_build_cells_sorts_on_threads_only_where_cells_are_few(monkeypatch, rng):
    """build_cells takes the threaded sort where the foam has a cell a bubble or fewer (its
    ranges' counts stay small), the serial one elsewhere: the same cells either way."""
    calls = []
    real = nb._counting_sort_par
    monkeypatch.setattr(nb, "_counting_sort_par", lambda *a: calls.append(a[2]) or real(*a))
    s = rng.random((9000, 2))
    for side, threaded in ((30, True), (90, True), (150, False)):
        ncell = np.array([side, side, 1])
        want = nb._build_cells(s, ncell)
        with use_threads(2):
            got = nb.build_cells(s, ncell)
        for a, b in zip(got, want, strict=True):
            assert same(a, b)
        assert bool(calls) == threaded
        calls.clear()
