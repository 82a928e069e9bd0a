"""G*(omega) of the final states of hard cases is finite (docs/model.md §4). A coarsening state is
not
force-balanced, so its Hessian can be indefinite and G0 < 0 there is possible (measured: 3D);
the bounds 0 <= G0 <= G' <= G_aff, G'' >= 0 are asserted for the equilibrium lattice only."""

import numpy as np
import pytest

from foamlab.engine.rheology import gstar_spectrum

from .cases import R0, coarsen, explicit, generated, hex_lattice, run_checked

OMEGA = np.logspace(-5, 1, 25)


def _final(case):
    if case == "hex lattice phi=0.95":
        box, x = hex_lattice(6, 6, R0, 0.95)
        return run_checked(explicit(box, x, [R0] * len(x), [coarsen(t_star=0.5)]))
    dim, n = (2, 120) if case.startswith("2D") else (3, 250)
    sc = generated(dim, n, 0.95, [
        {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 200}}},
        coarsen(n_below=n - 20)], epsilon=2e-2, seed=5)
    return run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))


@pytest.mark.parametrize("case", ["hex lattice phi=0.95", "2D random phi=0.95",
                                  "3D random phi=0.95"])
def test_gstar_of_final_state_is_finite(case):
    out = _final(case)
    st = out.state
    # method "lu" (the exact reference): the default ("auto" -> rational Krylov) currently
    # raises LinAlgError on these states (projected damping matrix not positive definite)
    g = gstar_spectrum(st.x, st.rad, st.box, f0=out.sim.consts.f0, omega=OMEGA, method="lu")
    gp, gpp = np.asarray(g.g_prime), np.asarray(g.g_double_prime)
    assert np.all(np.isfinite(gp)) and np.all(np.isfinite(gpp))
    assert np.isfinite(g.g0) and np.isfinite(g.g_aff) and g.g_aff > 0
    if case.startswith("hex"):  # force-balanced: K positive semi-definite
        tiny = 1e-9 * g.g_aff
        assert -tiny <= g.g0 <= gp[0] + tiny and np.all(gp <= g.g_aff + tiny)
        assert np.all(gpp >= -tiny) and np.all(np.diff(gp) >= -tiny)
