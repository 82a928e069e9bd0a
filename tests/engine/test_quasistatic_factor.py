"""The quasistatic Hessian on the pair list's fixed superset pattern, and its factorisations
(docs/engine.md "Quasistatic coarsening": one symbolic analysis per pair list)."""

import numpy as np
import pytest
import scipy.sparse as sp

from foamlab.engine.neighbors import PairList
from foamlab.engine.quasistatic import _hessian_csc, _hessian_values, hessian_pattern
from foamlab.engine.rheology.direct import pardiso_available


def packing(n=60, phi=0.9, seed=2):
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.8, 1.2, n)
    side = float(np.sqrt(np.pi * (rad ** 2).sum() / phi))
    box = np.array([side, side])
    x = rng.uniform(0.0, side, (n, 2))
    pl = PairList(0.3)
    pl.ensure(x, rad, box, 0.0)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    return pl, r, d, s, n


def upper_to_full(data, indptr, indices, m):
    up = sp.csr_matrix((data, indices, indptr), shape=(m, m))
    low = up.T.tocsr()
    low.setdiag(0.0)
    return (up + low).toarray()


def test_values_on_the_superset_pattern_are_the_hessian():
    pl, r, d, s, n = packing()
    assert (d < s).sum() < len(d)  # some listed pairs do not touch: zeros in the pattern
    ref = sp.csc_matrix(_hessian_csc(r, d, s, pl.pi, pl.pj, n, 1.0, 0.25), shape=(2 * n,) * 2)
    indptr, indices, rank = hessian_pattern(pl.pi, pl.pj, n, 2)
    vals = _hessian_values(r, d, s, pl.pi, pl.pj, rank, indptr, n, 1.0, 0.25)
    full = upper_to_full(vals, indptr, indices, 2 * n)
    assert np.allclose(full, ref.toarray(), rtol=0, atol=1e-13)
    # the pattern holds every listed pair, touching or not: a contact change keeps it
    assert indices.shape[0] == (3 * n + 4 * len(np.unique(
        np.minimum(pl.pi, pl.pj) * n + np.maximum(pl.pi, pl.pj))))


@pytest.mark.parametrize("backend", ["native", "scipy", pytest.param(
    "pardiso", marks=pytest.mark.skipif(not pardiso_available(), reason="mkl not installed"))])
def test_factor_solves_and_tells_definite_from_indefinite(backend):
    from foamlab.engine.quasistatic import _new_factor

    pl, r, d, s, n = packing()
    indptr, indices, rank = hessian_pattern(pl.pi, pl.pj, n, 2)
    fac = _new_factor(indptr, indices, backend)
    for shift in (1e-6, 0.1):
        vals = _hessian_values(r, d, s, pl.pi, pl.pj, rank, indptr, n, 1.0, shift)
        full = upper_to_full(vals, indptr, indices, 2 * n)
        lam = np.linalg.eigvalsh(full).min()
        assert fac.factor(vals) == (lam > 0)
        if lam > 0:
            rhs = np.arange(2.0 * n)
            assert np.allclose(full @ fac.solve(rhs), rhs, rtol=1e-9, atol=1e-9)
    lam = np.linalg.eigvalsh(full).min()
    vals = _hessian_values(r, d, s, pl.pi, pl.pj, rank, indptr, n, 1.0, -lam - 1e-3)
    assert not fac.factor(vals)  # indefinite: refused
    with pytest.raises(RuntimeError):
        fac.solve(np.ones(2 * n))
    fac.close()


@pytest.mark.parametrize("dim, n", [(2, 700), (3, 300)])
def test_supernodal_cholesky_matches_the_dense_factorisation(dim, n):
    """The native factorisation on a contact network large enough for merged supernodes
    (explicit zeros in their blocks), dense panels and BLAS updates: its solves match the
    dense solve, it refuses a matrix with one negative eigenvalue, and it recovers after."""
    from foamlab.engine.sparse_cholesky import _PANEL, CholeskyPattern

    rng = np.random.default_rng(7 + dim)
    rad = rng.uniform(0.8, 1.2, n)
    vol = (np.pi * (rad ** 2).sum()) if dim == 2 else (4 / 3 * np.pi * (rad ** 3).sum())
    side = float((vol / 0.9) ** (1 / dim))
    box = np.full(dim, side)
    x = rng.uniform(0.0, side, (n, dim))
    pl = PairList(0.3)
    pl.ensure(x, rad, box, 0.0)
    indptr, indices, _ = hessian_pattern(pl.pi, pl.pj, n, dim)
    m = dim * n
    # a symmetric matrix on the pattern: random off-diagonal values, a diagonal that makes
    # it definite, then the same less a multiple of the identity that leaves one negative
    # eigenvalue
    vals = rng.normal(size=indices.shape[0])
    rows = np.repeat(np.arange(m), np.diff(indptr))
    diag = indices == rows
    vals[diag] = 0.0
    a = upper_to_full(vals, indptr, indices, m)
    lam = np.linalg.eigvalsh(a)
    vals[diag] = 1.0 - lam[0]
    full = upper_to_full(vals, indptr, indices, m)
    fac = CholeskyPattern(indptr, indices, m)
    widths = np.diff(fac._starts)
    heights = np.diff(fac._rp)
    assert widths.max() > 2 * _PANEL  # panels and their products are exercised
    assert fac._px[-1] > fac.factor_nnz  # merged supernodes hold explicit zeros
    assert (heights >= widths).all()
    assert fac.factor(vals)
    rhs = rng.normal(size=m)
    ref = np.linalg.solve(full, rhs)
    assert np.allclose(fac.solve(rhs), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    bad = vals.copy()
    bad[diag] -= 0.5 * (lam[1] - lam[0]) + 1.0  # lowest eigenvalue -> -(lam1 - lam0) / 2
    assert np.linalg.eigvalsh(upper_to_full(bad, indptr, indices, m))[0] < 0
    assert not fac.factor(bad)
    with pytest.raises(RuntimeError):
        fac.solve(rhs)
    assert fac.factor(vals)
    assert np.allclose(fac.solve(rhs), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_native_cholesky_of_the_smallest_patterns():
    from foamlab.engine.sparse_cholesky import CholeskyPattern

    empty = CholeskyPattern(np.zeros(1, np.int64), np.zeros(0, np.int64), 0)
    assert empty.factor(np.zeros(0)) and empty.solve(np.zeros(0)).shape == (0,)
    one = CholeskyPattern(np.array([0, 1]), np.array([0]), 1)
    assert one.factor(np.array([4.0])) and one.solve(np.array([2.0]))[0] == 0.5
    assert not one.factor(np.array([-1.0]))


def _final_radii(monkeypatch, backend):
    from foamlab.engine import quasistatic as qm
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    from .test_quasistatic import protocol

    monkeypatch.setenv("FOAMLAB_QS_BACKEND", backend)
    made = []
    new_factor = qm._new_factor
    monkeypatch.setattr(qm, "_new_factor", lambda *a: made.append(a) or new_factor(*a))
    sim = Simulation(load_scene(protocol(n=30, t_star=0.3, tol=1e-7, ftol=1e-10)))
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    # factorisation objects are reused on a pattern (the kept one and its spares): a new
    # object analyses the pattern again (the native backend's analysis costs more than a
    # factorisation of a small foam)
    analyses = done["integrator"]["quasistatic"]["analyses"]
    assert len(made) <= (qm.Equilibrium.SPARES + 1) * analyses, (len(made), analyses)
    return sim.state.ids.copy(), sim.state.rad.copy(), done


def test_backends_give_the_same_run_within_the_tolerance(monkeypatch):
    """The native Cholesky, SuperLU and (where installed) PARDISO factor the same matrices
    and agree on definiteness up to round-off: the runs agree to far better than tol."""
    backends = ["native", "scipy"] + (["pardiso"] if pardiso_available() else [])
    ids0, rad0, done0 = _final_radii(monkeypatch, backends[0])
    assert done0["integrator"]["quasistatic"]["analyses"] >= 1
    r_in = float(rad0.mean())
    for be in backends[1:]:
        ids, rad, _ = _final_radii(monkeypatch, be)
        assert np.array_equal(ids, ids0)
        assert np.abs(rad - rad0).max() < 1e-5 * r_in


def test_unknown_backend_is_refused(monkeypatch):
    from foamlab.engine.quasistatic import factor_backend

    monkeypatch.setenv("FOAMLAB_QS_BACKEND", "cholmod")
    with pytest.raises(ValueError, match="FOAMLAB_QS_BACKEND"):
        factor_backend()


def test_flow_budget_stops_the_gradient_flow_there():
    """A step above dt_star_event that would be rejected as an avalanche anyway stops its
    flow after avalanche_steps steps (the budget), instead of following it to the end."""
    from foamlab.engine.quasistatic import Equilibrium

    n = 40
    rng = np.random.default_rng(5)
    rad = rng.uniform(0.8, 1.2, n)
    side = float(np.sqrt(np.pi * (rad ** 2).sum() / 0.9))
    box = np.array([side, side])
    x = rng.uniform(0.0, side, (n, 2))
    pl = PairList(0.3)
    pl.ensure(x, rad, box, 0.0)
    eq = Equilibrium(pl, 1.0, 1.0, ftol=1e-10, max_steps=5000, newton_steps=0)
    xa = x.copy()
    ok, steps, fmax, _ = eq.relax(xa, rad, box, 0.0, budget=3)
    assert not ok and steps == 3 and fmax > 1e-10
    xb = x.copy()
    ok, steps, fmax, _ = eq.relax(xb, rad, box, 0.0)
    assert ok and steps > 3 and fmax < 1e-10


@pytest.mark.parametrize("xi", [3e-4, 3e-3, 3e-2, 0.3])
def test_bracket_locates_the_most_negative_curvature_within_a_factor_of_four(xi):
    # a small bubble squeezed between two big ones on a line at overlap xi: the tension terms
    # across the contacts make the Hessian indefinite; the Cholesky bracket (which replaced
    # SuperLU's pivots for the flow's first shift) puts the lowest eigenvalue within
    # (2c, c/2], or beyond 0.25 sigma0 gives -0.25 sigma0 (the flow then starts at sigma0,
    # its largest first shift, as before)
    import scipy.sparse as sp

    from foamlab.engine.neighbors import PairList
    from foamlab.engine.quasistatic import Equilibrium

    box = np.array([8.0, 8.0])
    gap = (1.0 + 0.3) * (1.0 - xi)
    x = np.array([[4.0 - gap, 4.0], [4.0, 4.0], [4.0 + gap, 4.0]])
    rad = np.array([1.0, 0.3, 1.0])
    pl = PairList(0.3)
    pl.build(x, rad, box, 0.0)
    eq = Equilibrium(pl, 1.0, 1.0, ftol=1e-10, max_steps=100)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    data = eq._matrix(x, r, d, s, 0.0)
    indptr, indices = eq._pat[3], eq._pat[4]
    m = indptr.shape[0] - 1
    up = sp.csr_matrix((data, indices, indptr), shape=(m, m)).toarray()
    dense = up + np.triu(up, 1).T
    lam = float(np.linalg.eigvalsh(dense).min())
    assert lam < -2.5e-4 * eq.sigma
    c = eq._bracket(data)
    if lam > -0.25 * eq.sigma:
        assert 0.5 <= lam / c < 2.0, (lam, c)
    else:
        assert c == -0.25 * eq.sigma
    assert eq._factor(x, r, d, s, np.zeros_like(x)) == -1 and eq._curvature == c
