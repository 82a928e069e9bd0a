"""A bubble pushed by a growing neighbour, with nothing holding it (docs/accuracy.md "The
quasistatic limit near jamming"). In the quasistatic limit the two touch at zero force, so with
the film law of docs/model.md (flux proportional to the contact length) no gas crosses between
them. An explicit run lags the moving equilibrium by an overlap O(epsilon), whose contact
length is O(sqrt(epsilon)): the gas it moves falls as sqrt(epsilon), not as epsilon, which is
why the explicit runs approach the quasistatic limit so slowly where such contacts abound."""

import math

import numpy as np

from foamlab.engine.simulation import Simulation
from foamlab.scene import load_scene

from .helpers import explicit_scene

# B grows from the donor D through the liquid (gas_bulk; D touches nothing) and pushes P
B, P, D = 0.8, 0.7, 0.4


def pushed_scene(method, epsilon, film=True, t_star=0.2):
    pos = [[3.0, 3.0], [3.0 + B + P + 1e-3, 3.0], [1.0, 1.0]]
    return explicit_scene(
        [6.0, 6.0], pos, [B, P, D],
        [{"effects": ["elastic", "gas_bulk"] + (["gas_film"] if film else []),
          "until": {"t_star": t_star}}],
        physics={"epsilon": epsilon, "r_min": 0.05, "gas_bulk_ratio": 1.0},
        integrator={"method": method, "tol": 1e-8, "quasistatic": {"tol": 1e-8, "ftol": 1e-12}},
        output={"series_dt_star": 0.05, "snapshots": 0})


def final(method, epsilon, film=True):
    sim = Simulation(load_scene(pushed_scene(method, epsilon, film)))
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    assert done["ok"], done["message"]
    st = sim.state
    order = np.argsort(st.ids)
    return st.vol[order].copy(), st.x[order].copy(), st.rad[order].copy()


def test_pushed_bubble_exchanges_no_film_gas_quasistatic_explicit_as_sqrt_eps():
    v_nofilm, _, _ = final("quasistatic", 1e-3, film=False)
    v_q, x_q, r_q = final("quasistatic", 1e-3)
    v0 = math.pi * np.array([B, P, D]) ** 2
    assert v_q[0] > 1.02 * v0[0]  # B grew ...
    assert x_q[1, 0] - x_q[0, 0] > B + P + 0.01  # ... and pushed P along
    # ... which rides on B's surface, touching it at zero force (as the overdamped flow
    # leaves it), not thrown off it
    assert abs(x_q[1, 0] - x_q[0, 0] - r_q[0] - r_q[1]) < 1e-9, x_q[1, 0] - x_q[0, 0] - r_q.sum()
    # at zero force the film moves no gas (the volumes without gas_film, but for the residual
    # overlap of at most ftol that the equilibrium leaves)
    assert np.abs(v_q - v_nofilm).max() < 1e-7 * v0[1], v_q - v_nofilm
    dev = []
    for eps in (1e-2, 1e-3, 1e-4):
        v, _, _ = final("pc2", eps)
        dev.append(abs(v[1] - v_q[1]) / v0[1])
    for a, b in zip(dev, dev[1:], strict=False):
        # sqrt(epsilon): a decade in epsilon divides it by sqrt(10) ~ 3.16, not by 10
        assert 2.3 < a / b < 4.5, dev
    assert dev[-1] > 100 * np.abs(v_q - v_nofilm).max() / v0[1]
