"""Analysis of run folders (a ``foamlab run --out`` folder, a job's results, each point of a
sweep): the coarsening exponent α on a window chosen by a stated rule, the consistency
exponents of ⟨A⟩ and N, the coarsening time τc, z against z_c, the radius PDF's collapse, τr
against age, and across φ the fits of τc ∝ (φ − φc)^(−β) and the τr collapse exponent.
docs/analysis.md describes every output field and rule. Pure numpy/scipy; imports nothing
from the engine's internals or the service."""

from .run import analyse_run, coarsening_rows, trusted_tau_r
from .rundata import RunData, RunFolderError, load_run, scene_value
from .runs import analyse_folder, analyse_runs, seed_mean

__all__ = ["RunData", "RunFolderError", "analyse_folder", "analyse_run", "analyse_runs",
           "coarsening_rows", "load_run", "scene_value", "seed_mean", "trusted_tau_r"]
