"""G*(omega) probes of a running foam (docs/model.md §4): a spectrum of the current state,
optionally of a copy first relaxed to a stable energy minimum (:mod:`.relax`). The run's own
state is never changed. Every record says whether its linearisation point was a true minimum
(``converged``, ``max_force``, ``min_eigenvalue``, ...) and why not (``reason``)."""

from __future__ import annotations

import math

import numpy as np


def relaxed_copy(state, f0: float, ftol: float, *, check_stability: bool = True,
                 max_pushes: int = 4):
    """A copy of ``state`` relaxed at frozen radii to a local energy minimum
    (:func:`foamlab.engine.relax.relax_to_minimum`: FIRE, Newton, saddle check and push-off).
    Returns ``(copy, RelaxReport)``."""
    from .relax import relax_to_minimum

    st = state.copy()
    rep = relax_to_minimum(st.x, st.rad, st.box, f0, ftol=ftol, tilt=st.tilt,
                           check_stability=check_stability, max_pushes=max_pushes)
    return st, rep


def _unrelaxed_report(state, f0: float, ftol: float, check_stability: bool):
    """The same checks for a state that is not relaxed (``probes.gstar.relax: false``)."""
    from .relax import relax_to_minimum

    st = state.copy()
    return relax_to_minimum(st.x, st.rad, st.box, f0, ftol=ftol, tilt=st.tilt, max_steps=0,
                            newton_steps=0, check_stability=check_stability, max_pushes=0)


def gstar_probe(state, probe, consts, t_star: float, target: float) -> dict:
    """The spectrum of ``state`` on the probe's omega grid, as a gstar frame's data (without
    its index); ``probe`` is the scene's ``probes.gstar`` block, ``target`` the requested t*."""
    from .rheology import gstar_spectrum

    check = bool(getattr(probe, "stability_check", True))
    pushes = int(getattr(probe, "max_pushes", 4))
    if probe.relax:
        st, rep = relaxed_copy(state, consts.f0, probe.relax_ftol, check_stability=check,
                               max_pushes=pushes)
    else:
        st, rep = state, _unrelaxed_report(state, consts.f0, probe.relax_ftol, check)
    omega = np.logspace(math.log10(probe.omega.min), math.log10(probe.omega.max),
                        probe.omega.points)
    spec = gstar_spectrum(st.x, st.rad, st.box, f0=consts.f0, omega=omega,
                          damping=probe.damping, tilt=st.tilt, mu0=consts.mu0)
    eps = consts.epsilon if consts.epsilon > 0 else None
    d = spec.to_dict(t=float(state.t), t_star=t_star, epsilon=eps)
    d["t_star_target"] = float(target)
    d.update(record_flags(rep, spec))
    d["relaxed"] = None if not probe.relax else {
        "steps": rep.fire_steps + rep.newton_steps,
        "max_force_over_f0": float(rep.max_force), "energy": float(rep.energy)}
    return d


def record_flags(rep, spec) -> dict:
    """The honesty fields of a gstar record (docs/model.md §4) from a relaxation report and
    the spectrum: ``converged``, ``max_force``, ``min_eigenvalue``, ``stable``, ``fire_steps``,
    ``newton_steps``, ``pushes``, ``unjammed``, ``shear_stable``, ``reason``; ``tau_r`` is
    nulled when the state is not a converged minimum."""
    unjammed = bool(rep.unjammed or spec.unjammed)
    converged = bool(rep.converged)
    reasons = [] if rep.reason is None else [rep.reason]
    shear_stable = unjammed or spec.g0 >= -1e-8 * abs(spec.g_aff)
    if not shear_stable:
        reasons.append(f"G0 = {spec.g0:.3g} < 0: unstable to shear (relaxed energy concave "
                       "in the strain)")
    out = {
        "converged": converged,
        "max_force": float(rep.max_force),
        "min_eigenvalue": rep.min_eigenvalue,
        "stable": rep.stable,
        "fire_steps": int(rep.fire_steps),
        "newton_steps": int(rep.newton_steps),
        "pushes": int(rep.pushes),
        "unjammed": unjammed,
        "shear_stable": bool(shear_stable),
        "reason": "; ".join(reasons) or None,
    }
    if not converged or unjammed:
        out["tau_r"] = None
    return out
