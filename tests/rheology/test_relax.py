"""The linearisation point of G* is a true minimum or says so (engine/relax.py,
docs/rheology.md "Relaxation to a minimum").

Checks against things the relaxation does not compute itself: brute-force forces and energies
(tests/rheology/packings.py), a finite-difference Hessian diagonalised densely, a square lattice
that is a known unstable equilibrium, and the paper's protocol near jamming.
"""

from __future__ import annotations

import numpy as np
import pytest
from packings import _fd_hessian, energy_and_gradient, random_packing

import foamlab
from foamlab.engine import relax as relax_mod
from foamlab.engine.minimize import fire_relax
from foamlab.engine.prepare import generated_state
from foamlab.engine.relax import EIG_TOL, newton_relax, relax_to_minimum, stability
from foamlab.engine.rheology import genuine_crossing_time, gstar_spectrum
from foamlab.scene.presets import paper_scene


def square_lattice(m, overlap=0.1):
    """m x m monodisperse discs on a square lattice, compressed: every force balanced by
    symmetry, and unstable (it buckles towards a triangular packing)."""
    g = np.stack(np.meshgrid(np.arange(m), np.arange(m), indexing="ij"), -1).reshape(-1, 2)
    x = g.astype(float) + 0.5
    rad = np.full(m * m, 0.5 * (1.0 + overlap))
    return x, rad, np.array([float(m), float(m)])


def dense_projected_min_eig(x, rad, box, f0=1.0):
    """Smallest eigenvalue / k of the finite-difference Hessian of the bubbles in contact,
    restricted (orthonormal basis) to the complement of the global translations."""
    n, dim = x.shape
    h = _fd_hessian(x, rad, box, 0.0, f0)
    _, g = energy_and_gradient(x, rad, box, 0.0, f0)
    row = np.abs(h).reshape(n, dim, n * dim).sum(axis=(1, 2))
    sel = np.flatnonzero(row > 0)
    dofs = (sel[:, None] * dim + np.arange(dim)).ravel()
    h = h[np.ix_(dofs, dofs)]
    m = len(dofs)
    trans = np.zeros((m, dim))
    for a in range(dim):
        trans[a::dim, a] = 1.0
    q, _ = np.linalg.qr(np.hstack([trans, np.eye(m)]))
    comp = q[:, dim:m]
    w = np.linalg.eigvalsh(comp.T @ h @ comp)
    return float(w[0] / (f0 / (2.0 * rad.mean())))


@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "sparse"])
def test_min_eigenvalue_equals_dense_eigvalsh(sparse, monkeypatch):
    if sparse:  # the shift-invert path on a small system
        monkeypatch.setattr(relax_mod, "_DENSE_MAX", 0)
    p = random_packing(40, 2, 0.9, seed=3)
    st = stability(p.positions, p.radii, p.box, 1.0)
    ref = dense_projected_min_eig(p.positions, p.radii, p.box)
    assert ref > 1e-4  # a stable minimum with a clear gap (a meaningful comparison)
    assert st.min_eigenvalue == pytest.approx(ref, rel=1e-5)
    x, rad, box = square_lattice(6)
    st = stability(x, rad, box, 1.0)
    ref = dense_projected_min_eig(x, rad, box)
    assert ref < -0.1
    assert st.min_eigenvalue == pytest.approx(ref, rel=1e-5)


@pytest.mark.parametrize("m", [4, 12], ids=["dense", "sparse"])
def test_saddle_is_detected_and_relaxed_off(m):
    x, rad, box = square_lattice(m)
    e0 = energy_and_gradient(x, rad, box)[0]
    # FIRE alone stays on the saddle: every force is zero by symmetry
    y = x.copy()
    steps, fmax, _ = fire_relax(y, rad, box, 1.0, ftol=1e-10)
    assert steps == 0 and fmax < 1e-12 and np.array_equal(y, x)
    assert stability(x, rad, box, 1.0).min_eigenvalue < -0.1
    rep = relax_to_minimum(x, rad, box, 1.0, ftol=1e-10)
    assert rep.converged and rep.reason is None and rep.pushes >= 1
    assert rep.min_eigenvalue >= -EIG_TOL and rep.stable
    e, g = energy_and_gradient(x, rad, box)
    assert e < 0.9 * e0 and rep.energy == pytest.approx(e, rel=1e-9)
    assert np.sqrt((g**2).sum(1)).max() < 1.01e-10
    assert dense_projected_min_eig(x, rad, box) >= -1e-6 if m == 4 else True


def test_saddle_that_stays_is_marked():
    x, rad, box = square_lattice(4)
    rep = relax_to_minimum(x, rad, box, 1.0, max_pushes=0)
    assert not rep.converged and rep.stable is False and rep.pushes == 0
    assert rep.min_eigenvalue < -0.1 and "saddle" in rep.reason


@pytest.fixture(scope="module")
def loose():
    """A generated 2D state at phi 0.88 (engine preparation), not relaxed."""
    st = generated_state(2, 2, 150, 0.006, 0.2, 0.1, 0.88)
    return st.x.copy(), st.rad.copy(), st.box.copy(), float(st.rad.mean())


def test_newton_finishes_where_fire_is_stopped_early(loose):
    x, rad, box, f0 = (a.copy() if isinstance(a, np.ndarray) else a for a in loose)
    _, fmax, _ = fire_relax(x, rad, box, f0, ftol=1e-10, max_steps=600)
    assert fmax > 1e-6
    steps, fmax, _ = newton_relax(x, rad, box, f0, ftol=1e-10)
    _, g = energy_and_gradient(x, rad, box, 0.0, f0)
    assert fmax < 1e-10 and np.sqrt((g**2).sum(1)).max() < 1.01e-10 * f0 and steps < 60


def test_unconverged_relaxation_says_why(loose):
    x, rad, box, f0 = (a.copy() if isinstance(a, np.ndarray) else a for a in loose)
    rep = relax_to_minimum(x, rad, box, f0, max_steps=20, newton_steps=0, stall_steps=None)
    assert not rep.converged and rep.max_force > 1e-10
    assert "largest force" in rep.reason and rep.fire_steps == 20


def test_relaxation_is_deterministic(loose):
    out = []
    for _ in range(2):
        x, rad, box, f0 = (a.copy() if isinstance(a, np.ndarray) else a for a in loose)
        fire_relax(x, rad, box, f0, max_steps=800)
        rep = relax_to_minimum(x, rad, box, f0, stall_steps=5)
        out.append((x, rep))
    assert np.array_equal(out[0][0], out[1][0]) and out[0][1] == out[1][1]
    assert out[0][1].converged and out[0][1].newton_steps > 0  # the Newton path was taken


def test_unjammed_state_reports_zero_modulus():
    rng = np.random.default_rng(4)
    n = 80
    rad = rng.normal(1.0, 0.2, n)
    side = np.sqrt(np.pi * np.sum(rad**2) / 0.5)
    x = rng.uniform(0.0, side, (n, 2))
    box = np.array([side, side])
    rep = relax_to_minimum(x, rad, box, 1.0)
    assert rep.converged and rep.unjammed and rep.stable
    spec = gstar_spectrum(x, rad, box, f0=1.0, omega=np.logspace(-4, 1, 12))
    assert spec.unjammed and spec.tau_r is None and spec.g0 == 0.0
    assert np.all(spec.g_prime == 0.0) and np.all(spec.g_double_prime == 0.0)


def test_genuine_crossing_rule():
    w = np.logspace(-3, 3, 31)
    g0, eta = 2.0, 0.5
    g1, g2 = np.full_like(w, g0), eta * w
    assert genuine_crossing_time(w, g1, g2, g0, 10.0) == pytest.approx(eta / g0, rel=1e-12)
    # G0 <= 0 (a negative plateau crossing a loss modulus): no tau_r
    assert genuine_crossing_time(w, -g1, g2 - 4.0, -g0, 10.0) is None
    assert genuine_crossing_time(w, g1 * 0, g2, 0.0, 10.0) is None
    # G'' above G' already at the lowest frequency: the plateau is not on the grid
    assert genuine_crossing_time(w, g1, g2 + 3.0, g0, 10.0) is None
    # no crossing at all
    assert genuine_crossing_time(w, g1, 1e-6 * w, g0, 10.0) is None
    # a sign change within noise of G_aff (G' - G'' ~ 1e-12 G_aff) is not a crossing
    tiny = 1e-12 * np.sign(np.cos(w))
    assert genuine_crossing_time(w, g1, g1 - tiny, g0, 10.0) is None


def _paper_small(phi, n=80, ages=(1, 3)):
    sc = paper_scene(phi, n=n, seed=2)
    sc["probes"]["gstar"]["at_t_star"] = list(ages)
    sc["probes"]["gstar"]["omega"]["points"] = 16
    sc["stages"][2]["until"] = {"n_below": 10, "t_star": max(ages) + 0.01}
    sc["output"] = {"series_dt_star": 1.0, "snapshots": 0}
    return sc


@pytest.mark.parametrize("phi", [0.87, 0.878])
def test_paper_protocol_near_jamming_gives_trusted_or_marked_spectra(phi):
    res = foamlab.run(_paper_small(phi))
    assert len(res.gstar) == 2
    for g in res.gstar:
        assert g["converged"] is True, g["reason"]
        assert g["max_force"] < 1e-10 and g["stable"] is True
        assert g["min_eigenvalue"] is None or g["min_eigenvalue"] >= -EIG_TOL
        if g["unjammed"]:
            assert g["tau_r"] is None and max(map(abs, g["g_prime"])) <= 1e-8 * g["g_aff"]
        elif g["g0"] < -1e-8 * g["g_aff"]:  # marked: stable at fixed strain, not to shear
            assert g["shear_stable"] is False and "G0" in g["reason"] and g["tau_r"] is None
        else:
            assert g["shear_stable"] is True and g["reason"] is None
        if g["tau_r"] is not None:
            assert g["g0"] > 0


def test_probe_of_unrelaxed_state_is_marked():
    sc = _paper_small(0.9, ages=(1,))
    sc["probes"]["gstar"]["relax"] = False
    (g,) = foamlab.run(sc).gstar
    assert g["relaxed"] is None and g["converged"] is False and g["tau_r"] is None
    assert g["max_force"] > 1e-10 and "largest force" in g["reason"]
    assert g["fire_steps"] == 0 and g["newton_steps"] == 0
