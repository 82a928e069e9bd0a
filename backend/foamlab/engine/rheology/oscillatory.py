"""Storage and loss moduli from a simulated oscillatory-shear stress signal.

The time-domain counterpart of :func:`.spectrum.gstar_spectrum`: a scene with the ``shear``
effect in oscillatory mode, ``gamma(t) = gamma0 sin(omega (t - t0))``, records the virial
``shear_stress``; in linear response it is ``sigma(t) = a + gamma0 (G' sin + G'' cos)`` with
``G* = G' + i G''`` (Ferry, *Viscoelastic Properties of Polymers*, 3rd ed., Wiley 1980, ch. 1),
which the mean-field-damping spectrum predicts (benchmarks/rheology_crosscheck.py).
"""

from __future__ import annotations

import numpy as np


def fit_oscillatory_moduli(t, stress, *, gamma0: float, omega: float, t0: float = 0.0,
                           t_from: float | None = None) -> tuple[float, float]:
    """Storage and loss moduli ``(G', G'')`` from a stress signal under oscillatory shear.

    Least-squares fit of ``stress(t) = a + gamma0 (G' sin(omega tau) + G'' cos(omega tau))``,
    ``tau = t - t0``, over the samples with ``t >= t_from`` (after the transients; default: all).
    ``t`` [k] are the actual sample times (rows land at the first step at or after their nominal
    time, so they need not be evenly spaced); ``stress`` [k] the series ``shear_stress``.
    For ``gamma(t) = gamma0 sin(omega tau)`` linear response gives exactly this form with
    ``G* = G' + i G''`` (Ferry, *Viscoelastic Properties of Polymers*, ch. 1).
    """
    t = np.asarray(t, dtype=np.float64)
    stress = np.asarray(stress, dtype=np.float64)
    sel = np.ones(t.shape, dtype=bool) if t_from is None else t >= t_from
    if int(sel.sum()) < 4:
        raise ValueError("fit_oscillatory_moduli: fewer than 4 samples in the fit window")
    phase = omega * (t[sel] - t0)
    design = np.stack([np.ones(phase.shape), np.sin(phase), np.cos(phase)], axis=1)
    coef = np.linalg.lstsq(design, stress[sel], rcond=None)[0]
    return float(coef[1] / gamma0), float(coef[2] / gamma0)
