"""Elastic effect: the analytic pair relaxation, forces = -grad E, energy never rises."""

import numpy as np
import pytest

import foamlab
from foamlab.engine.effects.elastic import elastic_forces
from foamlab.engine.neighbors import PairList

from .helpers import explicit_scene, pair_energy


@pytest.mark.parametrize("dim", [2, 3])
def test_two_touching_bubbles_overlap_decays_exponentially(dim):
    """d(delta)/dt = -2 F0 delta / s  =>  delta(t) = delta0 exp(-2 F0 t / s), followed over
    1.25 decay times (F0 t/s = 0.625) at tol 1e-8 to 1e-5 relative."""
    r1, r2 = 0.05, 0.07
    s = r1 + r2
    d0 = 0.9 * s
    box = [1.0] * dim
    p1 = [0.5] * dim
    p2 = [0.5 + d0] + [0.5] * (dim - 1)
    sc = explicit_scene(box, [p1, p2], [r1, r2],
                        [{"effects": ["elastic"], "until": {"t": 1.5}}],
                        integrator={"method": "pc2", "tol": 1e-8},
                        output={"series_dt": 0.02, "snapshots": 0})
    res = foamlab.run(sc)
    f0 = 0.5 * (r1 + r2)  # F0 = sigma0 <R_in>
    t = res.series["t"]
    # overlap from the elastic energy: U = (F0/2) s (delta/s)^2
    delta = np.sqrt(2 * res.series["energy"] * s / f0)
    expected = (s - d0) * np.exp(-2 * f0 * t / s)
    assert len(t) > 20 and t[-1] == pytest.approx(1.5)
    np.testing.assert_allclose(delta, expected, rtol=1e-5)


@pytest.mark.parametrize("dim", [2, 3])
def test_forces_are_minus_energy_gradient(dim, rng):
    n = 40
    box = np.full(dim, 1.0)
    rad = rng.uniform(0.08, 0.14, n) * (0.5 if dim == 2 else 0.8)
    x = rng.uniform(0, 1, (n, dim))
    f0 = 0.01
    pl = PairList(0.01)
    pl.build(x, rad, box, 0.0)
    v = np.zeros_like(x)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    e = elastic_forces(r, d, s, pl.pi, pl.pj, f0, v)
    assert e == pytest.approx(pair_energy(x, rad, box, f0), rel=1e-12)
    h = 1e-7
    for i in rng.choice(n, 8, replace=False):
        for k in range(dim):
            xp = x.copy()
            xp[i, k] += h
            xm = x.copy()
            xm[i, k] -= h
            grad = (pair_energy(xp, rad, box, f0) - pair_energy(xm, rad, box, f0)) / (2 * h)
            assert v[i, k] == pytest.approx(-grad, rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("method", [{"method": "pc2", "tol": 1e-6},
                                    {"method": "euler", "dt": 0.05}])
def test_elastic_relaxation_never_raises_the_energy(method):
    sc = {"n": 120, "phi": 0.88, "seed": 3, "integrator": method,
          "stages": [{"effects": ["elastic"], "until": {"t": 20.0}}],
          "output": {"series_dt": 0.2, "snapshots": 0}}
    res = foamlab.run(sc)
    e = res.series["energy"]
    assert len(e) > 50
    assert np.all(np.diff(e) <= 1e-15 * e[0])
    assert e[-1] < 0.5 * e[0]
