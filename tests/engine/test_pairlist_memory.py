"""The pair list holds one generation of its arrays: a rebuild frees the previous list (and the
geometry derived from it) before it scans, its buffers are sized from the last count, and an
interrupted build leaves the list invalid rather than half replaced."""

import weakref

import numba
import numpy as np
import pytest

from foamlab.engine import neighbors as nb
from foamlab.engine.errors import DriftedState
from foamlab.engine.parallel import use_threads

from .helpers import random_foam


def foam(dim, n, seed=5):
    return random_foam(dim, n, seed=seed, phi=0.85)


def same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _spy(monkeypatch, seen):
    """Record the build's buffer capacity and which watched arrays are alive at the scan."""
    for name in ("_pairs_from_cells", "_pairs_from_cells_par"):
        orig = getattr(nb, name)

        def wrapped(*a, _orig=orig):
            seen.append((a[-1], [r() is not None for r in seen_refs]))
            return _orig(*a)
        monkeypatch.setattr(nb, name, wrapped)


seen_refs: list = []


@pytest.mark.parametrize("threads", [1, 2], ids=["serial", "threaded"])
@pytest.mark.parametrize("dim", [2, 3])
def test_rebuild_frees_the_previous_list_before_it_scans(monkeypatch, dim, threads):
    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("one thread here")
    n = 9000  # above MIN_BUBBLES (set here): the threaded build runs with 2 threads
    monkeypatch.setattr(nb, "MIN_BUBBLES", 8000)
    x, rad, box = foam(dim, n)
    pl = nb.PairList(0.3)
    with use_threads(threads):
        pl.build(x, rad, box, 0.0, wrap=True)
        r, d, s = pl.geometry(x, rad, box, 0.0)
        start, inc = pl.incidence(n)
        seen_refs[:] = [weakref.ref(a) for a in (pl.pi, pl.pj, pl.m, r, d, s, inc)]
        del r, d, s, start, inc
        seen: list = []
        _spy(monkeypatch, seen)
        pl.build(x, rad, box, 0.0, wrap=True)
    assert seen and seen[0][1] == [False] * 7  # nothing of the old list alive at the scan
    seen_refs.clear()


def test_dynamics_keeps_no_evaluation_across_a_rebuild(monkeypatch):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    sc = load_scene({"n": 400, "dim": 3, "phi": 0.72, "seed": 2,
                     "integrator": {"method": "euler", "dt": 0.1},
                     "stages": [{"effects": ["elastic"], "until": {"steps": 5}}],
                     "output": {"snapshots": 0}})
    sim = Simulation(sc)
    dyn = sim._make_dynamics(0)
    dyn.start(0.0, sim.state)
    st = sim.state
    with use_threads(1):
        fx, fv = np.zeros_like(st.x), np.zeros_like(st.vol)
        dyn.upkeep(st)
        ev = dyn.evaluate(st.t, st.x, st.rad, st.box, st.tilt, fx, fv, check_pairs=False)
        r = ev.geometry()[0]
        seen_refs[:] = [weakref.ref(r), weakref.ref(ev.pi)]
        del ev, r
        seen: list = []
        _spy(monkeypatch, seen)
        st.x += 0.6 * sim.pairs.skin  # beyond half the skin: the next upkeep rebuilds
        dyn.upkeep(st)
    assert seen and seen[0][1] == [False, False]
    seen_refs.clear()


@pytest.mark.parametrize("threads", [1, 2], ids=["serial", "threaded"])
def test_build_buffers_follow_the_last_count_and_overflow_rebuilds(monkeypatch, threads):
    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("one thread here")
    n = 9000
    x, rad, box = foam(3, n)
    ref = nb.PairList(0.3)
    with use_threads(threads):
        ref.build(x.copy(), rad, box, 0.0, wrap=True)
        seen: list = []
        _spy(monkeypatch, seen)
        seen_refs.clear()
        pl = nb.PairList(0.3)
        pl.build(x.copy(), rad, box, 0.0, wrap=True)
        pl.build(x.copy(), rad, box, 0.0, wrap=True)
        assert seen[0][0] == 8 * n  # no count yet: 8 per bubble
        assert seen[1][0] <= 1.25 * ref.n_pairs + 1024 < 8 * n
        pl._cap = 16  # far too small: the scan overflows and is redone, never truncated
        pl.build(x.copy(), rad, box, 0.0, wrap=True)
    assert len(seen) >= 4
    for a, b in ((ref.pi, pl.pi), (ref.pj, pl.pj), (ref.m, pl.m)):
        assert same(a, b)
    assert pl.m.dtype == np.int8


def test_unwrapped_build_images_and_drift():
    x, rad, box = foam(3, 500)
    wrapped = nb.PairList(0.3)
    wrapped.build(x.copy(), rad, box, 0.0, wrap=True)
    rng = np.random.default_rng(1)
    k = rng.integers(-60, 61, size=x.shape)
    xu = x + k * box
    pl = nb.PairList(0.3)
    pl.build(xu, rad, box, 0.0, wrap=False)
    assert same(pl.pi, wrapped.pi) and same(pl.pj, wrapped.pj)
    expect = wrapped.m.astype(np.int64) + k[wrapped.pi] - k[wrapped.pj]
    assert np.array_equal(pl.m.astype(np.int64), expect) and pl.m.dtype == np.int8
    # a drift beyond the int8 images stops the build, and the list is then invalid (rebuilt
    # by the next ensure), not a mix of the old and the new list
    xd = xu.copy()
    xd[pl.pi[0]] += 300 * box
    with pytest.raises(DriftedState):
        pl.build(xd, rad, box, 0.0, wrap=False)
    assert pl.n_pairs == 0 and pl.m.shape[0] == 0
    assert not pl.is_valid(xu, rad, box, 0.0)
    assert pl.ensure(xu, rad, box, 0.0)
    assert same(pl.pi, wrapped.pi) and pl.n_pairs == wrapped.n_pairs


@pytest.mark.parametrize("method", ["euler", "pc2"])
def test_integrator_steps_hold_no_reference_arrays_across_a_rebuild(monkeypatch, method):
    """The fused step loops read the list's reference positions and radii (the skin shift)
    and must let go of them before the evaluation or housekeeping that may rebuild: at every
    scan of a stepping run, the previous build's reference arrays are freed."""
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    integ = {"method": "euler", "dt": 0.1} if method == "euler" else {"method": "pc2",
                                                                       "tol": 1e-4}
    effects = ["elastic"] if method == "euler" else ["elastic", "gas_film"]
    sc = load_scene({"n": 400, "dim": 2, "phi": 0.9, "seed": 2, "integrator": integ,
                     "physics": {"epsilon": 0.05},
                     "stages": [{"effects": effects, "until": {"steps": 10**6}}],
                     "output": {"snapshots": 0}})
    sim = Simulation(sc)
    dyn = sim._make_dynamics(0)
    dyn.start(0.0, sim.state)
    real = nb.PairList.build
    checked = []

    def build(self, *a, **k):
        refs = [weakref.ref(v) for v in (self._x_ref, self._rad_ref) if v is not None]
        seen_refs[:] = refs
        out = real(self, *a, **k)
        checked.append(len(refs))
        return out

    seen: list = []
    _spy(monkeypatch, seen)
    monkeypatch.setattr(nb.PairList, "build", build)
    with use_threads(1):
        for _ in range(150):
            sim.integrator.step(dyn, sim.state)
    seen_refs.clear()
    assert sum(c == 2 for c in checked) >= 2  # rebuilds of a built list happened
    assert all(not any(alive) for _, alive in seen), seen
