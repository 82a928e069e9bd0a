"""The real-pole rational Krylov solver and its factorisation backends (docs/rheology.md
"Solvers").

Every comparison is against an independent solve: one complex LU per frequency (``"lu"``) or
the dense modal decomposition. Both backends are exercised where PARDISO (the ``mkl`` package)
is installed; the SuperLU fallback always is.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest
import scipy.sparse as sp

from foamlab.engine.minimize import fire_relax
from foamlab.engine.prepare import generated_state
from foamlab.engine.rheology import complex_modulus, gstar_spectrum, realkrylov, response_matrices
from foamlab.engine.rheology.direct import (
    ENV_VAR,
    SymmetricPencil,
    pardiso_available,
    symmetric_backend,
    symmetric_pattern,
)
from foamlab.engine.rheology.pencil import STATIC_CACHE, static_schur

BACKENDS = ["scipy", pytest.param("pardiso", marks=pytest.mark.skipif(
    not pardiso_available(), reason="PARDISO needs the mkl package (foamlab[fast])"))]
OMEGA = np.logspace(-5, 1, 40)


@pytest.fixture(scope="module")
def relaxed_2d():
    st = generated_state(1, 2, 300, 0.006, 0.21, 0.1, 0.9)
    fire_relax(st.x, st.rad, st.box, 0.006, ftol=1e-10)
    return st


@pytest.fixture(scope="module")
def relaxed_3d():
    st = generated_state(2, 3, 150, 0.006, 0.21, 0.1, 0.72)
    fire_relax(st.x, st.rad, st.box, 0.006, ftol=1e-10)
    return st


def _mats(st, damping="contact"):
    return response_matrices(st.x, st.rad, st.box, f0=0.006, damping=damping)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("damping", ["contact", "mean_field"])
@pytest.mark.parametrize("which", ["2d", "3d"])
def test_real_krylov_equals_one_lu_per_frequency(relaxed_2d, relaxed_3d, which, damping,
                                                 backend):
    mats = _mats(relaxed_2d if which == "2d" else relaxed_3d, damping)
    assert mats.n_dofs > 400  # large enough that the space is far from complete
    info = {}
    got = complex_modulus(mats, OMEGA, method="krylov", backend=backend, info=info)
    ref = complex_modulus(mats, OMEGA, method="lu")
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-10
    assert info["backend"] == backend and info["method"] == "krylov"
    assert info["direct_solves"] == 0 and info["basis_size"] < mats.n_dofs // 2
    assert info["max_eta"] < 1e-6
    if damping == "contact":
        assert info["poles"][0] == 0.0  # the static pole comes first


def test_backends_agree_and_each_is_bit_reproducible(relaxed_2d):
    mats = _mats(relaxed_2d)
    names = ["scipy"] + (["pardiso"] if pardiso_available() else [])
    runs = {b: [complex_modulus(mats, OMEGA, method="krylov", backend=b) for _ in range(2)]
            for b in names}
    for a, b in runs.values():
        assert np.array_equal(a, b)
    first = runs[names[0]][0]
    for other in runs.values():
        assert np.max(np.abs(other[0] - first) / np.abs(first)) < 1e-11


def test_environment_variable_forces_the_fallback(relaxed_2d, monkeypatch):
    mats = _mats(relaxed_2d)
    monkeypatch.setenv(ENV_VAR, "scipy")
    assert symmetric_backend() == "scipy"
    info = {}
    forced = complex_modulus(mats, OMEGA, method="krylov", info=info)
    assert info["backend"] == "scipy"
    monkeypatch.setenv(ENV_VAR, "auto")
    info = {}
    chosen = complex_modulus(mats, OMEGA, method="krylov", info=info)
    assert info["backend"] == ("pardiso" if pardiso_available() else "scipy")
    assert np.max(np.abs(chosen - forced) / np.abs(forced)) < 1e-11
    monkeypatch.setenv(ENV_VAR, "umfpack")
    with pytest.raises(ValueError, match=ENV_VAR):
        complex_modulus(mats, OMEGA, method="krylov")
    if not pardiso_available():
        monkeypatch.setenv(ENV_VAR, "pardiso")
        with pytest.raises(ValueError, match="mkl"):
            complex_modulus(mats, OMEGA, method="krylov")


def test_solver_reports_method_and_backend_for_every_method(relaxed_2d):
    mats = _mats(relaxed_2d)
    for method, backend in (("lu", "scipy"), ("modal", "lapack"),
                            ("krylov_complex", "scipy")):
        info = {}
        complex_modulus(mats, OMEGA[:8], method=method, info=info)
        assert info == {"method": method, "backend": backend}
    with pytest.raises(ValueError, match="method"):
        complex_modulus(mats, OMEGA, method="cholesky")


@pytest.mark.parametrize("backend", BACKENDS)
def test_uncertified_frequencies_are_solved_directly(relaxed_2d, backend, monkeypatch):
    """A space too small to certify the grid (one pole, two block steps) must not be returned
    as it is: the frequencies it does not certify are solved by complex LU."""
    mats = _mats(relaxed_2d)
    monkeypatch.setattr(realkrylov, "DEPTH", 2)
    info = {}
    got = complex_modulus(mats, OMEGA, method="krylov", backend=backend, info=info)
    assert info["direct_solves"] > 0
    assert len(info["poles"]) == max(6, len(OMEGA) // 5)  # the whole pole budget was used
    ref = complex_modulus(mats, OMEGA, method="lu")
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-10


@pytest.mark.parametrize("backend", BACKENDS)
def test_floppy_packing_skips_the_static_pole(backend):
    """Unrelaxed random positions (floppy modes: K_pp singular with translations fixed): the
    sigma = 0 factorisation fails its residual check and the solver goes on without it."""
    rng = np.random.default_rng(4)
    n = 400
    radii = rng.normal(1.0, 0.2, n)
    side = np.sqrt(np.pi * np.sum(radii**2) / 0.75)
    x = rng.uniform(0.0, side, (n, 2))
    box = np.array([side, side])
    mats = response_matrices(x, radii, box, f0=1.0, damping="contact")
    omega = np.logspace(-3, 1, 20)
    info = {}
    got = complex_modulus(mats, omega, method="krylov", backend=backend, info=info)
    ref = complex_modulus(mats, omega, method="lu")
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-9
    g0_fresh = static_schur(mats, backend=backend)
    assert np.isfinite(g0_fresh)


@pytest.mark.parametrize("backend", BACKENDS)
def test_static_modulus_from_the_zero_pole(relaxed_3d, backend):
    mats = _mats(relaxed_3d)
    STATIC_CACHE.pop(id(mats), None)
    direct = static_schur(mats, backend="scipy")  # SuperLU of K_pp, no cache
    complex_modulus(mats, OMEGA, method="krylov", backend=backend)
    assert id(mats) in STATIC_CACHE
    assert abs(STATIC_CACHE[id(mats)] - direct) < 1e-11 * abs(direct)
    key = id(mats)
    del mats
    gc.collect()
    assert key not in STATIC_CACHE  # dropped with its matrices


def test_spectrum_g0_and_low_frequency_plateau(relaxed_3d):
    st = relaxed_3d
    spec = gstar_spectrum(st.x, st.rad, st.box, f0=0.006, omega=np.logspace(-8, 1, 45),
                          method="krylov")
    assert spec.g0 > 0
    assert abs(spec.g_prime[0] - spec.g0) < 1e-6 * spec.g0


@pytest.mark.parametrize("backend", BACKENDS)
def test_symmetric_backend_solves_indefinite_systems(backend):
    rng = np.random.default_rng(0)
    m = 300
    a = sp.random(m, m, density=0.02, random_state=1)
    k = (a + a.T - 0.5 * sp.eye(m)).tocsr()  # indefinite
    b = sp.diags(rng.uniform(0.5, 1.5, m)).tocsr()
    pencil = SymmetricPencil(k, b, backend=backend)
    rhs = rng.standard_normal((m, 3))
    for sigma in (0.0, 0.3, 2.0):
        x = pencil.factor(sigma).solve(rhs)
        assert pencil.residual(sigma, rhs, x) < 1e-10
    pencil.close()


def test_symmetric_pattern_stores_every_diagonal_entry():
    k = sp.csr_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 0.0]]))
    b = sp.csr_matrix(np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    indptr, indices, kd, bd = symmetric_pattern(k, b)
    up = sp.csr_matrix((kd, indices, indptr), shape=(3, 3))
    assert np.array_equal(up.toarray(), np.triu(k.toarray()))
    rows = np.repeat(np.arange(3), np.diff(indptr))
    assert set(rows[indices == rows]) == {0, 1, 2}
    assert np.array_equal(sp.csr_matrix((bd, indices, indptr), shape=(3, 3)).toarray(),
                          np.triu(b.toarray()))


@pytest.mark.skipif(not pardiso_available(), reason="PARDISO needs the mkl package")
def test_pardiso_solves_without_refinement_on_an_exact_cholesky(relaxed_3d):
    """A Cholesky solve is exact to round-off: PARDISO must not refine it (refining every
    solve, iparm[7] > 0, made each solve 2.6x slower), and the solve stays accurate."""
    from foamlab.engine.rheology.pencil import reduced_blocks

    kpp, kpg, bpp, bpg = reduced_blocks(_mats(relaxed_3d), remove_translation=True)
    pencil = SymmetricPencil(kpp, bpp, backend="pardiso")
    try:
        rhs = np.stack([kpg, bpg], axis=1)
        for sigma in (0.0, 1.0):
            x = pencil.factor(sigma).solve(rhs)
            assert pencil.residual(sigma, rhs, x) < 1e-12
            impl = pencil._impl._spd  # still positive definite: the Cholesky handle
            assert impl._iparm[6] == 0  # refinement steps performed by the last solve
    finally:
        pencil.close()
