"""G*(omega) of the bubble model (docs/model.md §4, Tighe PRL 107, 158303, 2011).

Every check compares with something independent of the solver: the curvature of the relaxed
(or affinely strained) energy computed by brute force, a dense numpy solve with the
translations projected out by an orthonormal basis, or an analytic limit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from packings import Packing, energy_and_gradient, random_packing, relax

from foamlab.engine.geometry import brute_force_contacts
from foamlab.engine.observables import rattler_analysis
from foamlab.engine.rheology import (
    complex_modulus,
    crossing_time,
    gstar_spectrum,
    response_matrices,
)

# (dim, phi, seed): small jammed packings with one rattler each and G0 > 0.
PACKINGS = {2: (2, 0.9, 3), 3: (3, 0.7, 2)}


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def packing(request) -> Packing:
    dim, phi, seed = PACKINGS[request.param]
    return random_packing(50, dim, phi, cv=0.2, seed=seed)


def _spectrum(p: Packing, omega, **kw):
    return gstar_spectrum(p.positions, p.radii, p.box, f0=p.f0, omega=omega, **kw)


def _sheared_energy(p: Packing, gamma: float, relaxed: bool) -> float:
    """E at Lees–Edwards strain ``gamma``: affine map x -> x + gamma y e_x, then (optionally)
    re-relaxed at fixed tilt."""
    x = p.positions.copy()
    x[:, 0] += gamma * x[:, 1]
    if relaxed:
        x, e, fmax = relax(x, p.radii, p.box, tilt=gamma, f0=p.f0)
        assert fmax < 1e-11
        return e
    return energy_and_gradient(x, p.radii, p.box, gamma, p.f0)[0]


def _dense_gstar(p: Packing, omega, damping):
    """Reference: dense Schur complement with the rigid translations of the whole particle
    space removed by an orthonormal basis of their complement (not by fixing a bubble)."""
    mats = response_matrices(p.positions, p.radii, p.box, f0=p.f0, damping=damping)
    k = mats.kpp.toarray()
    b = mats.bpp.toarray()
    m, dim = mats.n_dofs, mats.dim
    trans = np.zeros((m, dim))
    for a in range(dim):
        trans[a::dim, a] = 1.0
    q, _ = np.linalg.qr(np.hstack([trans, np.eye(m)]))
    comp = q[:, dim:m]  # orthonormal complement of the translations
    out = []
    for w in omega:
        a_pp = comp.T @ (k + 1j * w * b) @ comp
        a_pg = comp.T @ (mats.kpg + 1j * w * mats.bpg)
        a_gg = mats.kgg + 1j * w * mats.bgg
        out.append((a_gg - a_pg @ np.linalg.solve(a_pp, a_pg)) / mats.volume)
    return np.array(out), mats


def test_packing_is_relaxed_and_jammed(packing):
    _, grad = energy_and_gradient(packing.positions, packing.radii, packing.box)
    assert np.abs(grad).max() < 1e-11
    spec = _spectrum(packing, [1.0])
    assert spec.g0 > 0.0
    z = 2 * spec.n_contacts / (len(packing.radii) - spec.n_rattlers)
    assert z > 2 * packing.dim  # above isostatic: jammed


def test_static_modulus_is_curvature_of_relaxed_energy(packing):
    spec = _spectrum(packing, [1.0])
    mats = response_matrices(packing.positions, packing.radii, packing.box, f0=packing.f0)
    v = packing.volume
    e0 = _sheared_energy(packing, 0.0, relaxed=True)
    gammas = np.array([-8e-4, -4e-4, -2e-4, 2e-4, 4e-4, 8e-4])
    de = np.array([_sheared_energy(packing, g, relaxed=True) - e0 for g in gammas]) / v
    # Fit dE/V = sigma g + G0 g^2/2 + c3 g^3 + c4 g^4.
    design = np.stack([gammas, gammas**2 / 2, gammas**3, gammas**4], axis=1)
    sigma_fit, g0_fit, *_ = np.linalg.lstsq(design, de, rcond=None)[0]
    assert sigma_fit == pytest.approx(mats.stress, rel=1e-5, abs=1e-9 * spec.g_aff)
    assert g0_fit == pytest.approx(spec.g0, rel=1e-4)
    # With the predicted sigma and G0 the remainder is O(gamma^3).
    pos = gammas > 0
    remainder = np.abs(de - mats.stress * gammas - spec.g0 * gammas**2 / 2)[pos]
    slope = np.polyfit(np.log(gammas[pos]), np.log(remainder), 1)[0]
    assert 2.6 < slope < 3.4


def test_affine_modulus_is_curvature_of_affine_energy(packing):
    spec = _spectrum(packing, [1.0])
    # G_aff is defined on the rattler-free packing (docs/model.md §4: remove rattlers first); in
    # 3D a
    # rattler with 3 contacts can carry force, so drop the rattlers before straining.
    pairs, _ = brute_force_contacts(packing.positions, packing.radii, packing.box)
    keep, _, _ = rattler_analysis(len(packing.radii), pairs[:, 0], pairs[:, 1], packing.dim)
    assert np.sum(~keep) == spec.n_rattlers
    core = Packing(packing.positions[keep], packing.radii[keep], packing.box)
    h = 1e-4
    e = [_sheared_energy(core, g, relaxed=False) for g in (-h, 0.0, h)]
    curvature = (e[0] - 2 * e[1] + e[2]) / h**2 / packing.volume
    assert spec.g_aff == pytest.approx(curvature, rel=1e-6)
    assert spec.g_aff > spec.g0 > 0.0


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_matrices_symmetric_and_damping_positive(packing, damping):
    mats = response_matrices(
        packing.positions, packing.radii, packing.box, f0=packing.f0, damping=damping
    )
    k = mats.full_k().toarray()
    b = mats.full_b().toarray()
    assert np.abs(k - k.T).max() < 1e-14 * np.abs(k).max()
    assert np.abs(b - b.T).max() == 0.0
    eig_b = np.linalg.eigvalsh(b)
    assert eig_b.min() > -1e-12 * eig_b.max()
    # A relaxed packing is a minimum of the energy at fixed strain: K_pp >= 0, with exactly
    # dim zero modes (the translations) once rattlers are gone.
    eig_k = np.linalg.eigvalsh(mats.kpp.toarray())
    assert eig_k.min() > -1e-10 * eig_k.max()
    assert np.sum(eig_k < 1e-9 * eig_k.max()) == packing.dim
    if damping == "contact":
        assert np.sum(np.linalg.eigvalsh(mats.bpp.toarray()) < 1e-12) == packing.dim


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
@pytest.mark.parametrize("method", ["lu", "krylov", "modal"])
def test_sparse_solvers_equal_dense_solve(packing, damping, method):
    omega = np.logspace(-6, 3, 45)
    ref, mats = _dense_gstar(packing, omega, damping)
    got = complex_modulus(mats, omega, method=method)
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-9


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_low_frequency_limit_is_static_modulus(packing, damping):
    spec = _spectrum(packing, [1e-9, 1e-8], damping=damping)
    assert spec.g_prime[0] == pytest.approx(spec.g0, rel=1e-6)
    # Kelvin–Voigt-like onset of the loss modulus: G'' proportional to omega.
    assert spec.g_double_prime[1] / spec.g_double_prime[0] == pytest.approx(10.0, rel=1e-4)


def test_contact_damping_high_frequency_plateau_and_viscosity(packing):
    spec = _spectrum(packing, [1e6, 1e7, 1e8], damping="contact")
    g1, g2, w = spec.g_prime, spec.g_double_prime, spec.omega
    assert g1[2] == pytest.approx(g1[1], rel=1e-6)  # G' -> G_inf
    assert g1[1] > spec.g0
    # G'' -> eta_inf omega with eta_inf V = B_gg - B_gp B_pp^-1 B_pg (the dissipation that
    # non-affine motion cannot remove in a periodic cell).
    mats = response_matrices(packing.positions, packing.radii, packing.box, f0=packing.f0)
    b = mats.bpp.toarray()
    free = np.ones(mats.n_dofs, dtype=bool)
    free[mats.fixed_dofs()] = False
    eta = (mats.bgg - mats.bpg[free] @ np.linalg.solve(b[np.ix_(free, free)], mats.bpg[free]))
    eta /= mats.volume
    assert eta > 0.0
    assert g2[2] / w[2] == pytest.approx(eta, rel=1e-6)


def test_mean_field_high_frequency_is_affine_and_lossless(packing):
    spec = _spectrum(packing, [1e5, 1e6], damping="mean_field")
    assert spec.g_prime[1] == pytest.approx(spec.g_aff, rel=1e-8)
    assert 0.0 < spec.g_double_prime[1] < 1e-4 * spec.g_aff
    # G'' ~ 1/omega at high frequency.
    assert spec.g_double_prime[0] / spec.g_double_prime[1] == pytest.approx(10.0, rel=1e-3)


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_crossover_time_is_a_true_crossing(packing, damping):
    omega = np.logspace(-6, 4, 80)
    spec = _spectrum(packing, omega, damping=damping)
    diff = spec.g_prime - spec.g_double_prime
    if damping == "mean_field" and spec.tau_r is None:
        # Mean-field drag bounds G'' (it decays as 1/omega), so G' may stay above it.
        assert np.all(diff > 0.0)
        return
    assert spec.tau_r is not None  # contact damping: G'' ~ eta_inf omega must overtake G_inf
    wx = 1.0 / spec.tau_r
    below, above = omega < wx, omega > wx
    assert diff[below][-1] > 0.0 > diff[above][0]  # G' > G'' just below, G' < G'' just above
    assert np.all(diff[below] > 0.0)  # and it is the lowest-frequency crossing
    # On a finer grid the crossing stays put.
    fine = _spectrum(packing, np.logspace(np.log10(wx) - 0.2, np.log10(wx) + 0.2, 41),
                     damping=damping)
    assert fine.tau_r == pytest.approx(spec.tau_r, rel=1e-2)


def test_crossing_time_of_kelvin_voigt_solid():
    omega = np.logspace(-3, 3, 31)
    g0, eta = 2.0, 0.5  # G' = G0, G'' = eta omega: crossing at omega = G0/eta
    tau = crossing_time(omega, np.full_like(omega, g0), eta * omega)
    assert tau == pytest.approx(eta / g0, rel=1e-12)
    assert crossing_time(omega, np.full_like(omega, g0), 1e-6 * omega) is None


def test_rattler_does_not_change_modulus(packing):
    """A far-away extra bubble touching nothing is a rattler and leaves G* unchanged."""
    omega = np.logspace(-4, 2, 7)
    base = _spectrum(packing, omega)
    # Put a tiny bubble at the point farthest from every centre (on a coarse grid).
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 15)] * packing.dim), -1)
    grid = grid.reshape(-1, packing.dim) * packing.box
    dr = grid[:, None, :] - packing.positions[None, :, :]
    dr -= packing.box * np.round(dr / packing.box)
    gap = (np.sqrt((dr**2).sum(-1)) - packing.radii).min(axis=1)
    spot = grid[np.argmax(gap)]
    assert gap.max() > 0.05
    x = np.vstack([packing.positions, spot])
    r = np.append(packing.radii, 0.04)
    more = gstar_spectrum(x, r, packing.box, f0=packing.f0, omega=omega)
    assert more.n_rattlers == base.n_rattlers + 1
    assert np.allclose(more.g_prime, base.g_prime, rtol=1e-12)
    assert np.allclose(more.g_double_prime, base.g_double_prime, rtol=1e-12)


def test_given_contacts_equal_found_contacts(packing):
    omega = np.logspace(-3, 1, 5)
    pairs, rij = brute_force_contacts(packing.positions, packing.radii, packing.box)
    a = _spectrum(packing, omega)
    b = _spectrum(packing, omega, pairs=pairs, rij=rij)
    assert np.allclose(a.g_prime, b.g_prime, rtol=1e-12)
    assert a.n_contacts == b.n_contacts


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_unjammed_packing_gives_finite_zero_modulus(damping):
    below = random_packing(60, 2, 0.6, seed=0)
    spec = gstar_spectrum(below.positions, below.radii, below.box, f0=1.0,
                          omega=np.logspace(-5, 2, 20), damping=damping)
    assert all(np.isfinite(v) for v in (spec.g0, spec.g_aff))
    assert np.all(np.isfinite(spec.g_prime)) and np.all(np.isfinite(spec.g_double_prime))
    assert abs(spec.g0) < 1e-12 and np.abs(spec.g_prime).max() < 1e-12
    assert spec.n_rattlers == 60 and spec.tau_r is None


@pytest.mark.parametrize("damping", ["contact", "mean_field"])
def test_unrelaxed_loose_packing_with_rattlers_is_finite(damping):
    """Random positions at phi 0.6, not relaxed: overlaps, many rattlers, clusters."""
    rng = np.random.default_rng(4)
    n = 200
    radii = rng.normal(1.0, 0.2, n)
    side = np.sqrt(np.pi * np.sum(radii**2) / 0.6)
    x = rng.uniform(0.0, side, (n, 2))
    spec = gstar_spectrum(x, radii, np.array([side, side]), f0=1.0,
                          omega=np.logspace(-5, 2, 12), damping=damping)
    assert 0 < spec.n_rattlers < n
    assert np.isfinite(spec.g0)
    assert np.all(np.isfinite(spec.g_prime)) and np.all(np.isfinite(spec.g_double_prime))


def test_to_dict_has_the_gstar_json_keys(packing):
    omega = np.logspace(-3, 1, 4)
    spec = _spectrum(packing, omega)
    d = spec.to_dict(t=12.0, t_star=0.3, epsilon=1e-3)
    assert set(d) == {"t", "t_star", "omega", "omega_t_star", "g_prime", "g_double_prime",
                      "g0", "g_aff", "tau_r", "n_rattlers", "damping", "unjammed",
                      "solver"}
    assert d["unjammed"] is False  # jammed: a rigid backbone with G0 > 0
    assert np.allclose(d["omega_t_star"], omega / 1e-3)
    assert d["damping"] == "contact" and d["n_rattlers"] == spec.n_rattlers
    method, backend = d["solver"].split("/")  # the solver that computed it
    assert method in ("lu", "modal", "krylov", "krylov_complex")
    assert backend in ("pardiso", "scipy", "lapack")
    json.dumps(d)
    assert spec.to_dict()["omega_t_star"] is None
