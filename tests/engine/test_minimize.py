"""FIRE relaxation reaches force balance (checked by brute force), lowers the energy, and gives
G* about a true minimum (0 <= G0 <= G_aff)."""

import numpy as np
import pytest

from foamlab.engine.geometry import brute_force_contacts
from foamlab.engine.minimize import fire_relax
from foamlab.engine.prepare import generated_state
from foamlab.engine.rheology import gstar_spectrum

from .helpers import pair_energy


def brute_force_max_force(x, rad, box, f0):
    p, r = brute_force_contacts(x, rad, box)
    d = np.sqrt((r**2).sum(1))
    s = rad[p[:, 0]] + rad[p[:, 1]]
    g = (f0 * (1 - d / s) / d)[:, None] * r
    f = np.zeros_like(x)
    np.add.at(f, p[:, 0], -g)
    np.add.at(f, p[:, 1], g)
    return float(np.sqrt((f**2).sum(1)).max())


@pytest.mark.parametrize("dim,phi", [(2, 0.88), (3, 0.7)])
def test_fire_reaches_force_balance_and_a_modulus_about_a_minimum(dim, phi):
    st = generated_state(2, dim, 200, 0.006, 0.2, 0.1, phi)
    f0 = float(st.rad.mean())
    e0 = pair_energy(st.x, st.rad, st.box, f0)
    steps, fmax, energy = fire_relax(st.x, st.rad, st.box, f0, ftol=1e-10)
    assert fmax < 1e-10 and steps < 200_000
    assert brute_force_max_force(st.x, st.rad, st.box, f0) < 1.01e-10 * f0
    assert energy == pytest.approx(pair_energy(st.x, st.rad, st.box, f0), rel=1e-9)
    assert energy < e0
    g = gstar_spectrum(st.x, st.rad, st.box, f0=f0, omega=np.logspace(-4, 1, 12))
    assert -1e-9 * g.g_aff <= g.g0 <= g.g_aff
