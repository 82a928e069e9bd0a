"""The fused elastic pass (pair geometry computed in registers) gives the two-pass kernel's
bits, and a stage whose only pair effect is elastic uses it on long pair lists without
changing a trajectory."""

import numpy as np
import pytest

from foamlab.engine import neighbors as nb
from foamlab.engine.effects import elastic as el
from foamlab.engine.parallel import PAIR_BLOCK, n_blocks, use_threads

from .helpers import random_foam


def foam(dim, n, tilt, seed=3):
    return random_foam(dim, n, seed=seed, skin=0.3, tilt=tilt)


@pytest.mark.parametrize("dim,n,tilt", [(2, 18000, 0.0), (3, 8000, 0.0), (2, 18000, 0.3)],
                         ids=["2d", "3d", "2d-sheared"])
def test_fused_kernel_gives_the_two_pass_bits(dim, n, tilt):
    x, rad, box, pl = foam(dim, n, tilt)
    assert n_blocks(pl.n_pairs, PAIR_BLOCK) >= 2
    # strips of the fused pass (el.STRIP pairs) cross the sum blocks' ends, and the last is
    # a part strip
    assert PAIR_BLOCK % el.STRIP == 0 and pl.n_pairs % el.STRIP != 0
    q = 7  # a coincident pair: pushed apart along +x by both
    x[pl.pj[q]] = x[pl.pi[q]] - (box * pl.m[q]) if tilt == 0.0 else x[pl.pj[q]]
    rng = np.random.default_rng(0)
    start = rng.normal(size=x.shape)
    p = pl.n_pairs
    r, d, s = np.empty((p, dim)), np.empty(p), np.empty(p)
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, tilt, r, d, s)
    if tilt == 0.0:
        assert d[q] == 0.0
    a, b = start.copy(), start.copy()
    ea = el.scaled_elastic_forces(r, d, s, pl.pi, pl.pj, 1.3, 0.7, a)
    eb = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, tilt, 1.3, 0.7, b)
    assert ea == eb and a.tobytes() == b.tobytes()


def _count_calls(monkeypatch, name, calls):
    """Replace the elastic module's kernel ``name`` by one that appends to ``calls``."""
    orig = getattr(el, name)

    def spy(*a):
        calls.append(1)
        return orig(*a)
    monkeypatch.setattr(el, name, spy)


def _run(dim, effects, integ, fuse_min, monkeypatch, calls):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    monkeypatch.setattr(el, "FUSE_MIN_PAIRS", fuse_min)
    _count_calls(monkeypatch, "fused_elastic_forces", calls)
    stage = {"effects": effects, "until": {"steps": 60}}
    if "shear" in effects:
        stage["shear"] = {"rate": 2e-3}
    sc = load_scene({"n": 300, "dim": dim, "phi": 0.9 if dim == 2 else 0.75, "seed": 4,
                     "integrator": integ, "physics": {"epsilon": 1e-2},
                     "stages": [stage], "output": {"snapshots": 0}})
    sim = Simulation(sc)
    with use_threads(1):
        for _ in sim.frames():
            pass
    return sim.state.x.copy(), sim.state.vol.copy()


@pytest.mark.parametrize("dim,effects,integ,fused", [
    (2, ["elastic"], {"method": "euler", "dt": 0.1}, True),
    (3, ["elastic"], {"method": "pc2", "tol": 1e-5}, True),
    (2, ["elastic", "shear"], {"method": "pc2", "tol": 1e-5}, True),
    (2, ["elastic", "gas_film"], {"method": "pc2", "tol": 1e-5}, False),
], ids=["euler2d", "pc2-3d", "shear", "film-shares-geometry"])
def test_stage_trajectory_is_the_same_with_the_fused_pass(dim, effects, integ, fused,
                                                          monkeypatch):
    calls: list = []
    x0, v0 = _run(dim, effects, integ, 10**12, monkeypatch, calls)
    assert not calls
    x1, v1 = _run(dim, effects, integ, 0, monkeypatch, calls)
    assert bool(calls) == fused
    assert x0.tobytes() == x1.tobytes() and v0.tobytes() == v1.tobytes()


def test_fused_pass_gives_the_threaded_stored_geometry_bits(monkeypatch):
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread here")
    monkeypatch.setattr(el, "MIN_PAIRS", 8000)  # this list takes the threaded path
    x, rad, box, pl = foam(3, 8000, 0.0)
    p = pl.n_pairs
    r, d, s = np.empty((p, 3)), np.empty(p), np.empty(p)
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, r, d, s)
    start = np.random.default_rng(2).normal(size=x.shape)
    a, b = start.copy(), start.copy()
    with use_threads(2):  # the owner-block scatter on the stored geometry
        ea = el.elastic_forces_auto(r, d, s, pl, 1.1, 0.9, a)
    eb = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, 1.1, 0.9, b)
    assert ea == eb and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("dim,n,tilt", [(2, 18000, 0.0), (3, 8000, 0.0), (2, 18000, 0.3)],
                         ids=["2d", "3d", "2d-sheared"])
def test_threaded_fused_pass_gives_the_serial_bits(dim, n, tilt):
    """The threaded fused pass (owner blocks; the incoming cross pairs first) adds the serial
    scatter's terms in its order: the same forces and energy, byte for byte, on 1 and 2
    threads, a coincident pair included."""
    x, rad, box, pl = foam(dim, n, tilt)
    assert n_blocks(pl.n_pairs, PAIR_BLOCK) >= 2
    # strips of the fused pass (el.STRIP pairs) cross the sum blocks' ends, and the last is
    # a part strip
    assert PAIR_BLOCK % el.STRIP == 0 and pl.n_pairs % el.STRIP != 0
    q = 11
    if tilt == 0.0:
        x[pl.pj[q]] = x[pl.pi[q]] - (box * pl.m[q])
    start = np.random.default_rng(5).normal(size=x.shape)
    ref = start.copy()
    e_ref = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, tilt, 1.3, 0.7, ref)
    for k in (1, 2):
        got = start.copy()
        with use_threads(k):
            e = el.fused_elastic_threaded(x, rad, pl, box, tilt, 1.3, 0.7, got)
        assert e == e_ref and got.tobytes() == ref.tobytes()
    assert np.any(got != start)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_fused_strips_keep_the_nan_of_a_pair_at_a_non_finite_distance(bad):
    """The strips leave out pairs apart at a finite distance (they add exactly zero), but a
    pair at a NaN or infinite distance stays in: its NaN reaches the forces as in the two
    passes, so a non-finite state is still seen."""
    x, rad, box, pl = foam(2, 3000, 0.0)
    p = pl.n_pairs
    x = x.copy()
    x[pl.pj[p // 2], 0] = bad
    r, d, s = np.empty((p, 2)), np.empty(p), np.empty(p)
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, r, d, s)
    a, b = np.zeros_like(x), np.zeros_like(x)
    ea = el.scaled_elastic_forces(r, d, s, pl.pi, pl.pj, 1.0, 1.0, a)
    eb = el.fused_elastic_forces(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, 1.0, 1.0, b)
    assert np.isnan(a).any() and a.tobytes() == b.tobytes()
    assert ea == eb or (np.isnan(ea) and np.isnan(eb))


@pytest.mark.parametrize("dim", [2, 3])
def test_elastic_and_film_in_one_pass_give_the_separate_passes_bits(dim):
    """fused_elastic_film against the stored geometry, the elastic pass and the film pass:
    forces, energy and volume rates byte for byte, with vanished bubbles (radius 0), a
    coincident pair and strips crossing the sum blocks' ends."""
    from foamlab.engine.effects import gas_film as gf

    x, rad, box, pl = foam(dim, 18000 if dim == 2 else 8000, 0.0)
    assert n_blocks(pl.n_pairs, PAIR_BLOCK) >= 2 and pl.n_pairs % el.STRIP != 0
    rad = rad.copy()
    rad[[pl.pi[3], pl.pj[40]]] = 0.0
    q = 7
    x[pl.pj[q]] = x[pl.pi[q]] - box * pl.m[q]
    p = pl.n_pairs
    r, d, s = np.empty((p, dim)), np.empty(p), np.empty(p)
    nb.pair_geometry(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, r, d, s)
    rng = np.random.default_rng(1)
    f_start, v_start = rng.normal(size=x.shape), rng.normal(size=len(x))
    fa, va, fb, vb = f_start.copy(), v_start.copy(), f_start.copy(), v_start.copy()
    ea = el.scaled_elastic_forces(r, d, s, pl.pi, pl.pj, 1.3, 0.7, fa)
    gf.film_rates(d, s, pl.pi, pl.pj, rad, 0.4, dim, va)
    eb = el.fused_elastic_film(x, rad, pl.pi, pl.pj, pl.m, box, 0.0, 1.3, 0.7, 0.4, fb, vb)
    assert ea == eb
    assert fa.tobytes() == fb.tobytes() and va.tobytes() == vb.tobytes()


def _coarsen(dim, fuse, monkeypatch, calls):
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    monkeypatch.setattr(el, "FUSE_FILM", fuse)
    _count_calls(monkeypatch, "fused_elastic_film", calls)
    sc = load_scene({
        "n": 260, "dim": dim, "phi": 0.9 if dim == 2 else 0.75, "seed": 8,
        "physics": {"epsilon": 0.05}, "integrator": {"method": "pc2", "tol": 1e-5},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.6, "rate": 2}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": 230, "t_star": 50}},
        ],
        "output": {"series_dt_star": 0.5, "snapshots": 0}})
    sim = Simulation(sc)
    with use_threads(1):
        frames = list(sim.frames())
    return frames[-1].data, sim.state.x.copy(), sim.state.vol.copy(), sim.state.ids.copy()


@pytest.mark.parametrize("dim", [2, 3])
def test_a_coarsening_run_is_the_same_with_the_film_in_the_elastic_pass(dim, monkeypatch):
    calls: list = []
    done0, x0, v0, i0 = _coarsen(dim, False, monkeypatch, calls)
    assert not calls
    done1, x1, v1, i1 = _coarsen(dim, True, monkeypatch, calls)
    assert calls  # the one pass ran
    assert done0["stop_reason"] == done1["stop_reason"] == "completed"
    assert len(x1) < 260  # bubbles were removed on the way
    assert x0.tobytes() == x1.tobytes() and v0.tobytes() == v1.tobytes()
    assert i0.tobytes() == i1.tobytes()


@pytest.mark.parametrize("dim,tilt", [(2, 0.0), (3, 0.0), (2, -0.3)],
                         ids=["2d", "3d", "2d-sheared-negative"])
def test_pair_geometry_is_the_image_expression_bit_for_bit(dim, tilt):
    """The pair loops leave the image vector out for the pairs that have none and compute
    the image pairs again: the result is ``x_j - x_i + m_x lx + m_y tilt ly`` (and so on)
    as numpy evaluates it, byte for byte, in the stored geometry, its threaded loop and the
    fused passes' strips, a pair at a signed-zero distance included (-0.0 - +0.0 + 0 lx is
    +0.0)."""
    x, rad, box, pl = foam(dim, 12000 if dim == 2 else 6000, tilt)
    pi, pj, m = pl.pi, pl.pj, pl.m
    img = pl.images
    assert np.array_equal(img, np.flatnonzero(np.any(m != 0, axis=1)))
    assert img.dtype == np.uint64 and 0 < img.size < pl.n_pairs
    plain = np.flatnonzero(~np.any(m != 0, axis=1))
    q = plain[3]  # a pair without image at a -0.0 x offset
    x[pi[q], 0] = 0.0
    x[pj[q], 0] = -0.0
    if dim == 3:
        x[pj[q], 2] = -0.0
        x[pi[q], 2] = 0.0
    lx, ly = box[0], box[1]
    ref = np.empty((pl.n_pairs, dim))
    ref[:, 0] = x[pj, 0] - x[pi, 0] + m[:, 0] * lx + m[:, 1] * (tilt * ly)
    ref[:, 1] = x[pj, 1] - x[pi, 1] + m[:, 1] * ly
    if dim == 3:
        ref[:, 2] = x[pj, 2] - x[pi, 2] + m[:, 2] * box[2]
    assert np.signbit(ref[q, 0]) == False  # noqa: E712  (the zero terms made it +0.0)
    d2 = ref[:, 0] * ref[:, 0] + ref[:, 1] * ref[:, 1]
    d_ref = np.sqrt(d2 + ref[:, 2] * ref[:, 2] if dim == 3 else d2)
    p = pl.n_pairs
    for kern in (nb.pair_geometry, nb._pair_geometry_par):
        for given in (None, img):
            r, d, s = np.empty((p, dim)), np.empty(p), np.empty(p)
            kern(x, rad, pi, pj, m, box, tilt, r, d, s, given)
            assert r.tobytes() == ref.tobytes() and d.tobytes() == d_ref.tobytes()
            assert s.tobytes() == (rad[pi] + rad[pj]).tobytes()
    # the fused passes' strips: the two-pass forces of the reference geometry
    a, b = np.zeros_like(x), np.zeros_like(x)
    ea = el.scaled_elastic_forces(ref, d_ref, rad[pi] + rad[pj], pi, pj, 1.3, 0.7, a)
    eb = el.fused_elastic_forces(x, rad, pi, pj, m, box, tilt, 1.3, 0.7, b, img)
    assert ea == eb and a.tobytes() == b.tobytes()


def test_the_list_finds_its_image_pairs_again_when_it_changes():
    x, rad, box, pl = foam(2, 3000, 0.0)
    first = pl.images
    assert pl.images is first  # kept while the list is the same
    k = int(pl.pi[first[0]])
    pl.drop_particle(k)
    again = pl.images
    assert again is not first
    assert np.array_equal(again, np.flatnonzero(np.any(pl.m != 0, axis=1)))
    x = np.delete(x, k, axis=0)
    rad = np.delete(rad, k)
    pl.build(x, rad, box, 0.0)
    assert np.array_equal(pl.images, np.flatnonzero(np.any(pl.m != 0, axis=1)))
