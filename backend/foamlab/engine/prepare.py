"""Initial states: the paper's generated packings (docs/model.md §3) or an explicit state."""

from __future__ import annotations

import numpy as np

from .geometry import volume_of
from .state import State


def draw_radii(rng: np.random.Generator, n: int, mean: float, cv: float, r_min: float):
    """Gaussian radii (mean, sd = cv*mean); draws that are non-positive or below
    ``r_min*mean`` are redrawn (docs/model.md §3)."""
    out = rng.normal(mean, cv * mean, n)
    bad = out < max(r_min * mean, np.finfo(float).tiny)
    while bad.any():
        out[bad] = rng.normal(mean, cv * mean, int(bad.sum()))
        bad = out < max(r_min * mean, np.finfo(float).tiny)
    return out


def generated_state(seed: int, dim: int, n: int, mean: float, cv: float, r_min: float,
                    phi_place: float) -> State:
    """n bubbles uniformly at random in a square/cubic box of gas fraction ``phi_place``."""
    rng = np.random.default_rng(seed)
    rad = draw_radii(rng, n, mean, cv, r_min)
    vol = volume_of(rad, dim)
    side = (vol.sum() / phi_place) ** (1.0 / dim)
    box = np.full(dim, side)
    x = rng.uniform(0.0, side, (n, dim))
    return State(x=x, vol=vol, rad=rad.copy(), box=box)


def explicit_state(box, positions, radii) -> State:
    box = np.array(box, dtype=np.float64)
    rad = np.array(radii, dtype=np.float64)
    x = np.array(positions, dtype=np.float64).reshape(len(rad), len(box))
    return State(x=x, vol=volume_of(rad, len(box)), rad=rad.copy(), box=box)


def initial_state(scene) -> State:
    """The scene's t = 0 state."""
    if scene.initial is not None:
        return explicit_state(scene.initial.box, scene.initial.positions, scene.initial.radii)
    return generated_state(scene.seed, scene.dim, scene.n, scene.radius.mean, scene.radius.cv,
                           scene.physics.r_min, scene.placement_phi())
