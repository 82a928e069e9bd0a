"""Jamming without coarsening (docs/jamming.md): random packings of the model's radius
distribution quenched to a stable energy minimum at a sweep of gas fractions, in 2D and 3D;
φ_J from p(φ) and z(φ), and the exponents of p, z − z_c and G0 (the fits:
:mod:`foamlab.analysis.jamming`). Runs its points through ``foamlab sweep``."""

from .measure import measure_point, measure_state
from .study import CONFIGS, jamming_study, point_scene

__all__ = ["CONFIGS", "jamming_study", "measure_point", "measure_state", "point_scene"]
