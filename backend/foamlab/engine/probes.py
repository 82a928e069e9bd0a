"""G*(omega) probes of a running foam (docs/model.md §4): a spectrum of the current state,
optionally
of a copy first relaxed to force balance. The run's own state is never changed."""

from __future__ import annotations

import math

import numpy as np


def relaxed_copy(state, f0: float, ftol: float):
    """A copy of ``state`` relaxed to force balance at frozen radii (FIRE on the elastic
    energy, largest net force below ``ftol * F0``): linear response is taken about a minimum.
    Returns ``(copy, {"steps", "max_force_over_f0", "energy"})``."""
    from .minimize import fire_relax

    st = state.copy()
    steps, fmax, energy = fire_relax(st.x, st.rad, st.box, f0, ftol=ftol, tilt=st.tilt)
    return st, {"steps": steps, "max_force_over_f0": float(fmax), "energy": float(energy)}


def gstar_probe(state, probe, consts, t_star: float, target: float) -> dict:
    """The spectrum of ``state`` on the probe's omega grid, as a gstar frame's data (without
    its index); ``probe`` is the scene's ``probes.gstar`` block, ``target`` the requested t*."""
    from .rheology import gstar_spectrum

    st, relax_info = state, None
    if probe.relax:
        st, relax_info = relaxed_copy(state, consts.f0, probe.relax_ftol)
    omega = np.logspace(math.log10(probe.omega.min), math.log10(probe.omega.max),
                        probe.omega.points)
    spec = gstar_spectrum(st.x, st.rad, st.box, f0=consts.f0, omega=omega,
                          damping=probe.damping, tilt=st.tilt, mu0=consts.mu0)
    eps = consts.epsilon if consts.epsilon > 0 else None
    d = spec.to_dict(t=float(state.t), t_star=t_star, epsilon=eps)
    d["t_star_target"] = float(target)
    d["relaxed"] = relax_info
    return d
