"""The paper's study (Khakalo et al. 2018) for ``foamlab reproduce``: its plan as sweeps
(:mod:`.plan`), the claims table (:mod:`.claims`), the figures (:mod:`.figures`) and
``summary.json`` (:mod:`.results`). The sweeps run through ``foamlab sweep``'s functions
(:mod:`foamlab.cli.reproduce`); docs/reproduction.md describes the outputs."""

from .claims import build_claims
from .figures import collect_runs, figure_specs, render
from .plan import DEFAULT_SEEDS, MODES, SweepSpec, plan_document, study_plan
from .results import write_results

__all__ = ["DEFAULT_SEEDS", "MODES", "SweepSpec", "build_claims", "collect_runs",
           "figure_specs", "plan_document", "render", "study_plan", "write_results"]
