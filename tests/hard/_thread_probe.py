"""Run two hard cases and print a hash of every bit of their results (used by
test_threads.py in subprocesses with different thread settings).

With ``big`` as second argument: foams large enough that the engine takes its threaded
kernels (several reduction blocks of pairs and of coordinates), 2D and 3D, euler elastic and
pc2 elastic + gas_film (+ gas_bulk in 2D), a few steps each, then one series row; prints
``threaded=<bool>`` (whether the threaded kernels ran) before the hash.
"""

import hashlib
import sys

import numpy as np

sys.path.insert(0, sys.argv[1])

h = hashlib.sha256()
if len(sys.argv) > 2 and sys.argv[2] == "big":
    from foamlab.engine.observables import observe
    from foamlab.engine.parallel import MIN_PAIRS, MIN_VALUES, PAIR_BLOCK, n_blocks, threaded
    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    used = []
    for dim, n, phi in ((2, 17000, 0.9), (3, 12000, 0.75)):
        for effects, integ in ((["elastic"], {"method": "euler", "dt": 0.05}),
                               (["elastic", "gas_film"] + (["gas_bulk"] if dim == 2 else []),
                                {"method": "pc2", "tol": 1e-5})):
            sc = load_scene({"n": n, "dim": dim, "phi": phi, "seed": 5, "integrator": integ,
                             "physics": {"epsilon": 1e-2, "gas_bulk_ratio": 0.3},
                             "stages": [{"effects": effects, "until": {"steps": 10**6}}],
                             "output": {"snapshots": 0}}, max_n=10**6)
            sim = Simulation(sc)
            dyn = sim._make_dynamics(0)
            dyn.start(0.0, sim.state)
            for _ in range(12):
                sim.integrator.step(dyn, sim.state)
            st = sim.state
            own = sim.pairs._own  # the owner blocks of the threaded scatters, if built
            used.append(threaded(sim.pairs.n_pairs, MIN_PAIRS) and threaded(st.x.size,
                                                                             MIN_VALUES)
                        and n_blocks(sim.pairs.n_pairs, PAIR_BLOCK) > 1
                        and own is not None and own[1] is not None and len(own[1][0]) > 2)
            row = observe(st, sim.pairs, sim.consts, 0.0)
            for a in (st.x, st.vol, st.rad, sim.pairs.pi, sim.pairs.pj, sim.pairs.m):
                h.update(np.ascontiguousarray(a).tobytes())
            h.update(np.array(list(row.values()) + [sim.integrator.energy], float).tobytes())
    print(f"threaded={all(used)}")
    print(h.hexdigest())
    sys.exit(0)

from hard.cases import coarsen, compress_relax, generated, run_checked  # noqa: E402

from foamlab.engine.rheology import gstar_spectrum  # noqa: E402

for dim, n, phi in ((2, 60, 0.95), (3, 60, 0.8)):
    sc = generated(dim, n, phi, compress_relax(window=100) + [coarsen(n_below=n - 10)],
                   epsilon=5e-2, seed=21)
    out = run_checked(sc, every_step=False, allow=("completed", "bubble_too_large"))
    st = out.state
    for a in (st.x, st.vol, st.rad, st.box, st.ids):
        h.update(np.ascontiguousarray(a).tobytes())
    for r in out.rows:
        h.update(np.array(list(r.values()), dtype=float).tobytes())
    if dim == 3:
        continue  # (G* of this coarsened 3D state hits a singular damping matrix: see report)
    g = gstar_spectrum(st.x, st.rad, st.box, f0=out.sim.consts.f0,
                       omega=np.logspace(-4, 1, 12), method="lu")
    h.update(np.asarray(g.g_prime).tobytes() + np.asarray(g.g_double_prime).tobytes())
    h.update(np.array([g.g0]).tobytes())
print(h.hexdigest())
