"""Small scene builders shared by the engine tests."""

import math

import numpy as np


def explicit_scene(box, positions, radii, stages, **extra):
    sc = {
        "initial": {"box": list(map(float, box)),
                    "positions": np.asarray(positions, dtype=float).tolist(),
                    "radii": list(map(float, radii))},
        "stages": stages,
        "output": {"snapshots": 2},
    }
    for k, v in extra.items():
        sc[k] = v
    return sc


def pair_energy(x, rad, box, f0, tilt=0.0):
    """Brute-force Durian energy sum_(i<j) (f0/2) s (1 - d/s)^2."""
    from foamlab.engine.geometry import brute_force_contacts

    p, r = brute_force_contacts(x, rad, box, tilt)
    d = np.sqrt((r**2).sum(1))
    s = rad[p[:, 0]] + rad[p[:, 1]]
    return float((0.5 * f0 * s * (1 - d / s) ** 2).sum())


def reference_contact_area(d, ri, rj, dim):
    """Contact area A_ij (docs/model.md §1), written independently of the engine."""
    if d >= ri + rj:
        return 0.0
    if d < max(ri, rj):
        h2 = min(ri, rj) ** 2
    else:
        h2 = max(ri**2 - ((d * d + ri * ri - rj * rj) / (2 * d)) ** 2, 0.0)
    return 2 * math.sqrt(h2) if dim == 2 else math.pi * h2


def random_foam(dim, n, *, seed, phi=0.9, skin=None, tilt=0.0):
    """n bubbles of radii N(1, 0.2) (clipped at 0.3) at random in a periodic box filled to
    ``phi``: (positions, radii, box), and a pair list built on them when ``skin`` is given."""
    from foamlab.engine import neighbors as nb

    rng = np.random.default_rng(seed)
    rad = rng.normal(1.0, 0.2, n).clip(0.3)
    c = np.pi if dim == 2 else 4 * np.pi / 3
    side = (c * (rad**dim).sum() / phi) ** (1 / dim)
    box = np.full(dim, side)
    x = rng.random((n, dim)) * side
    if skin is None:
        return x, rad, box
    pl = nb.PairList(skin)
    pl.build(x, rad, box, tilt, wrap=True)
    return x, rad, box, pl


def checkpoint_after(scene, steps: int) -> bytes:
    """The checkpoint of ``scene``'s run after its ``steps``-th accepted step (the bytes a
    stream's checkpoint frame carries at that point: Simulation.checkpoint), taken from a run
    that stops there."""
    import time

    from foamlab.engine.simulation import Simulation
    from foamlab.scene import load_scene

    sim = Simulation(load_scene(scene))
    for f in sim.frames(chunk_seconds=0.0):
        if f.kind == "progress" and sim.integrator.stats.accepted == steps:
            return sim.checkpoint(time.perf_counter())
    raise AssertionError(f"the run ended before step {steps}")
