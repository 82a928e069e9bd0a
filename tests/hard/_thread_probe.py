"""Run two hard cases and print a hash of every bit of their results (used by
test_threads.py in subprocesses with different thread settings)."""

import hashlib
import sys

import numpy as np

sys.path.insert(0, sys.argv[1])

from hard.cases import coarsen, compress_relax, generated, run_checked  # noqa: E402

from foamlab.engine.rheology import gstar_spectrum  # noqa: E402

h = hashlib.sha256()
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
