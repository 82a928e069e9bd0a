"""JAX-MD (CPU, float64) on the peers' workload (common.py): usage ``python jaxmd_peer.py N STEPS``.

Soft spheres with exponent 2: ``U = eps/2 (1 - d/sigma)^2`` with sigma_ij = R_i + R_j and
eps_ij = F0 sigma_ij gives the force F0 (1 - d/s), the engine's law; Brownian dynamics at
kT = 0 with gamma = mu0 is overdamped explicit Euler. Neighbour list: JAX-MD's cell list with
skin 0.2 <R>, updated every step inside a jitted loop of 100 steps (a rebuild only where a
particle moved more than half the skin).
"""

from __future__ import annotations

import os
import sys
import time
from importlib.metadata import version

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from common import DT, F0, MU0, SKIN, report, workload  # noqa: E402
from jax import lax  # noqa: E402
from jax_md import energy, partition, simulate, space  # noqa: E402

jax.config.update("jax_enable_x64", True)
CHUNK = 100


def main(n: int, steps: int) -> None:
    rad, side, x0 = workload(n)
    sigma = 2.0 * rad  # soft_sphere combines per-particle values by the arithmetic mean
    disp, shift = space.periodic(side)
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        disp, side, sigma=jnp.array(sigma), epsilon=jnp.array(F0 * sigma), alpha=2.0,
        dr_threshold=SKIN, capacity_multiplier=1.5, format=partition.OrderedSparse)
    init, apply = simulate.brownian(energy_fn, shift, dt=DT, kT=0.0, gamma=MU0)
    nbrs = neighbor_fn.allocate(jnp.array(x0))
    state = init(jax.random.PRNGKey(0), jnp.array(x0))

    @jax.jit
    def chunk(state, nbrs):
        def body(_, sn):
            s, nb = sn
            s = apply(s, neighbor=nb)
            return s, nb.update(s.position)
        return lax.fori_loop(0, CHUNK, body, (state, nbrs))

    state, nbrs = chunk(state, nbrs)  # compile and warm up
    jax.block_until_ready(state.position)
    done = 0
    t = time.perf_counter()
    while done < steps:
        state, nbrs = chunk(state, nbrs)
        if nbrs.did_buffer_overflow:
            nbrs = neighbor_fn.allocate(state.position)
        done += CHUNK
    jax.block_until_ready(state.position)
    report(f"jax-md-{version('jax-md')}-jax-{jax.__version__}", n, done, time.perf_counter() - t)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3000,
         int(sys.argv[2]) if len(sys.argv) > 2 else 2000)
