"""The scene: a complete, validated description of one simulation (docs/model.md §5).

Strict by design: unknown fields are errors (a typo must not pass silently), physical ranges
are checked, and every error names its field. Types are strict too (pydantic strict mode): a
boolean or a string is never a number ("n": true, "phi": "0.9" are refused); a JSON integer
is accepted for a number field, and a number with an integral value (``1e3``, ``300.0``) for an
integer field. Values that are meaningless, or would make a run never end, are refused at
their field: each field's description states its range. Every field carries a description
(with its unit: box units for lengths, mechanical time mu0/sigma0, <R_in>, F0, t*).
``Scene.model_json_schema()`` is what the API publishes. Per-effect parameter blocks come
from the effect registry: an effect that defines ``Params`` gets a stage field of its name
(``"compress": {...}``), allowed only in stages that list that effect.
"""

from __future__ import annotations

import math
import os
import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from ..engine.effects import REGISTRY

DEFAULT_MAX_N = 1_000_000


def max_n_limit() -> int:
    """The configured upper bound on n (``FOAMLAB_MAX_N``; default :data:`DEFAULT_MAX_N`)."""
    try:
        return int(os.environ.get("FOAMLAB_MAX_N", DEFAULT_MAX_N))
    except ValueError:
        return DEFAULT_MAX_N


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False, strict=True)


def _as_float(v: Any) -> Any:
    """numpy numbers are numbers (scenes built in Python); bools and strings stay as they are
    and are refused by strict validation."""
    if isinstance(v, np.floating | np.integer) and not isinstance(v, np.bool_):
        return float(v)
    return v


def _as_int(v: Any) -> Any:
    """An integral float (``1e3``) or a numpy integer is an integer; bools, strings and
    fractional numbers are refused by strict validation."""
    if isinstance(v, bool | np.bool_):
        return v
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating) and math.isfinite(v) and float(v).is_integer():
        return int(v)
    return v


Float = Annotated[float, BeforeValidator(_as_float)]
Int = Annotated[int, BeforeValidator(_as_int)]
PosFloat = Annotated[Float, Field(gt=0)]
#: lengths in box units: 1e-9 ... 1e12 (cubes and volumes stay far from under- and overflow)
Length = Annotated[Float, Field(ge=1e-9, le=1e12)]


class Radius(Strict):
    """Initial radius distribution: Gaussian, mean ``mean``, sd ``cv * mean`` (docs/model.md §3)."""

    mean: Float = Field(0.006, ge=1e-9, le=1e9, description="mean of the Gaussian radius "
                        "distribution, the nominal <R_in> (box units; 1e-9 to 1e9)")
    cv: Float = Field(0.21, ge=0, le=1.0, description="coefficient of variation of the radii: "
                      "standard deviation / mean (dimensionless, 0 to 1)")


class Initial(Strict):
    """An explicit initial state; n, phi and radius then come from it."""

    box: list[Length] = Field(description="box side lengths [Lx, Ly(, Lz)] (box units; each "
                              "1e-9 to 1e12)")
    positions: list[list[Float]] = Field(description="bubble centres, [n][dim] finite numbers "
                                         "(box units; each within 100 box sides of 0, i.e. "
                                         "|x_k| <= 100 L_k; wrapped into the box)")
    radii: list[Annotated[Float, Field(ge=1e-9, le=1e9)]] = Field(
        description="bubble radii, [n] (box units; each 1e-9 to 1e9); <R_in> is their mean")

    @model_validator(mode="after")
    def _consistent(self):
        dim = len(self.box)
        if dim not in (2, 3):
            raise ValueError("box must have 2 or 3 side lengths")
        if len(self.positions) != len(self.radii):
            raise ValueError(
                f"positions has {len(self.positions)} entries but radii has {len(self.radii)}"
            )
        if not self.radii:
            raise ValueError("at least one bubble is needed")
        for k, p in enumerate(self.positions):
            if len(p) != dim:
                raise ValueError(f"positions[{k}] has {len(p)} coordinates; the box has {dim}")
            if not all(math.isfinite(c) for c in p):
                raise ValueError(f"positions[{k}] is not finite")
            if any(abs(c) > 100.0 * b for c, b in zip(p, self.box, strict=True)):
                raise ValueError(f"positions[{k}] is more than 100 box sides from the box")
        return self


class Physics(Strict):
    """Physical constants (units: box units, mechanical time mu0/sigma0, F0 = sigma0 <R_in>)."""

    epsilon: Float = Field(1e-3, ge=0, description="coarsening rate epsilon = K/<R_in>^2 "
                           "(1/mechanical time), so t* = epsilon (t - t_gas); 0 (no gas "
                           "exchange) or 1e-12 and above; must be > 0 if a stage exchanges gas")
    r_min: Float = Field(0.1, ge=1e-6, lt=1, description="removal radius (<R_in>; 1e-6 to "
                         "below 1): a bubble smaller than r_min <R_in> is removed; also the "
                         "lower cut of the drawn radii")
    mu0: Float = Field(1.0, ge=1e-12, le=1e12, description="drag coefficient mu0 "
                       "(force/velocity; 1e-12 to 1e12), also the damping b of G*")
    sigma0: Float = Field(1.0, ge=1e-12, le=1e12, description="surface tension sigma0 "
                          "(force/length; 1e-12 to 1e12); the force scale is F0 = sigma0 <R_in>")
    gas_bulk_ratio: Float = Field(
        0.1, ge=0, le=1e6, description="K_b/K of the gas_bulk effect (dimensionless, 0 to "
        "1e6; used only in stages that list it)")

    @field_validator("epsilon")
    @classmethod
    def _epsilon_range(cls, v: float) -> float:
        if 0 < v < 1e-12:
            raise ValueError("must be 0 or at least 1e-12 (a smaller coarsening rate never "
                             "advances t* within a run)")
        return v


class QuasistaticParams(Strict):
    """Parameters of the quasistatic integrator (docs/engine.md "Quasistatic coarsening"):
    bubbles held at mechanical equilibrium, volumes advanced in t* by an adaptive
    AB2/trapezoid scheme."""

    ftol: Float = Field(1e-8, ge=1e-13, le=1e-2, description="equilibrium: every state is "
                        "relaxed until the largest net force is below ftol F0 (F0; 1e-13 to "
                        "1e-2)")
    tol: Float = Field(1e-6, ge=1e-12, le=1.0, description="error tolerance of a volume "
                       "step: the root mean square over bubbles of |R_predicted - "
                       "R_corrected| (<R_in>; 1e-12 to 1)")
    dt_star_initial: Float = Field(1e-3, ge=1e-12, le=1e6, description="first step (t*; "
                                   "1e-12 to 1e6)")
    dt_star_min: Float = Field(1e-10, ge=1e-14, le=1.0, description="step floor (t*; "
                               "1e-14 to 1): below it the run stops with 'step_floor'")
    dt_star_max: Float = Field(0.1, ge=1e-12, le=1e6, description="largest step (t*; "
                               "1e-12 to 1e6), above dt_star_min")
    jump: Float = Field(0.2, gt=0, le=100.0, description="a step whose re-equilibration moves "
                        "a bubble further than this is a rearrangement and is shrunk until it "
                        "is shorter than dt_star_event; Newton continuation that would move a "
                        "bubble further leaves the equilibration to the gradient flow "
                        "(<R_in>; above 0, at most 100)")
    avalanche_steps: Int = Field(100, ge=0, le=10**8, description="a step whose two "
                                 "equilibrations need more gradient-flow steps than this "
                                 "(Newton continuation gave up: the minimum disappeared) "
                                 "takes a rearrangement and is shrunk, like a jump, to "
                                 "dt_star_event (steps; 0 to 1e8)")
    dt_star_event: Float = Field(1e-4, ge=1e-14, le=1.0, description="resolution in t* to "
                                 "which rearrangements are located (t*; 1e-14 to 1)")
    newton_steps: Int = Field(8, ge=0, le=100, description="Newton continuation: iterations "
                              "on the sparse Hessian tried first in each equilibration, while "
                              "the Hessian is positive definite and each passes an Armijo "
                              "test on the energy; if they do not reach ftol the gradient "
                              "flow is followed from the same start (steps; 0: gradient flow "
                              "only; 0 to 100)")
    flow_step: Float = Field(0.05, ge=1e-6, le=1.0, description="gradient flow at frozen radii "
                             "(where a minimum disappeared): no bubble moves further than "
                             "this in one linearly implicit Euler step, which resolves the "
                             "path the overdamped dynamics takes (<R_in>; 1e-6 to 1)")
    max_relax_steps: Int = Field(5000, ge=10, le=10**8, description="gradient-flow steps "
                                 "allowed per equilibration; a step whose equilibration needs "
                                 "more is rejected and shrunk (steps; 10 to 1e8)")
    flow: Literal["explicit", "implicit"] = Field(
        "implicit", description="the gradient flow followed where Newton continuation gives "
        "up (a rearrangement): 'explicit' (the overdamped dynamics at frozen radii by "
        "explicit Euler steps, O(N) each, a flow step being flow_chunk of them, polished by "
        "Newton once the contacts stop changing and the largest force is below polish_force) "
        "or 'implicit' (linearly implicit Euler steps of at most flow_step, one "
        "factorisation each)")
    flow_chunk: Int = Field(50, ge=1, le=10**6, description="explicit flow: Euler steps per "
                            "flow step (what max_relax_steps and avalanche_steps count; "
                            "1 to 1e6)")
    polish_force: Float = Field(1e-3, ge=1e-13, le=1.0, description="explicit flow: Newton "
                                "polishes the flow's end once a flow step changed no contact "
                                "and left the largest force below this (F0; 1e-13 to 1)")
    local_hops: Int = Field(0, ge=0, le=1000, description="implicit flow: relax a "
                            "rearrangement on the bubbles near it only (those carrying the "
                            "largest forces, Newton's failed move or the softest mode, widened "
                            "by this many rings of contact neighbours, grown while the flow "
                            "reaches fixed bubbles), the others held fixed, then Newton on the "
                            "whole foam; where that fails, the flow of the whole foam "
                            "(hops; 0: always the flow of the whole foam; 0 to 1000)")

    @model_validator(mode="after")
    def _order(self):
        if self.dt_star_min >= self.dt_star_max:
            raise ValueError("dt_star_min must be smaller than dt_star_max")
        return self


class Integrator(Strict):
    """Time integration (docs/model.md §3). Steps are in mechanical time (mu0/sigma0); a step below
    1e-15 (1e-12 for euler) is below the resolution of the clock at the times a run reaches
    and is refused; a step that still stops advancing the clock ends the run ("step_floor")."""

    method: Literal["pc2", "euler", "quasistatic"] = Field(
        "pc2", description="integrator: 'pc2' (adaptive predictor-corrector), 'euler' (fixed "
        "step) or 'quasistatic' (the epsilon -> 0 limit: gas stages with only elastic, "
        "gas_film, gas_bulk held at mechanical equilibrium, volumes advanced in t*; stages "
        "without gas exchange then run pc2); a stage may choose its own "
        "(stages[k].integrator.method)")
    tol: Float = Field(1e-6, ge=1e-14, le=1.0, description="pc2 error tolerance per step "
                       "(<R_in>; 1e-14 to 1: below 1e-14 is round-off)")
    dt: Float | None = Field(None, ge=1e-12, description="euler's fixed step (mechanical time, "
                             "at least 1e-12); required for euler, unused by pc2")
    dt_initial: Float = Field(1e-2, ge=1e-15, description="pc2's first step (mechanical time, "
                              "at least 1e-15)")
    dt_min: Float = Field(1e-10, ge=1e-15, description="pc2 step floor (mechanical time, at "
                          "least 1e-15): below it the run stops with 'step_floor'")
    dt_max: Float = Field(1e6, ge=1e-15, description="pc2's largest step (mechanical time); "
                          "must exceed dt_min")
    skin: Float = Field(0.5, ge=1e-3, le=10.0, description="Verlet skin of the pair list "
                        "(<R_in>; 1e-3 to 10; performance only)")
    quasistatic: QuasistaticParams = Field(QuasistaticParams(), description="parameters of "
                                           "the quasistatic method (used by the stages that "
                                           "run it)")

    @model_validator(mode="after")
    def _method_params(self):
        if self.method == "euler" and self.dt is None:
            raise ValueError("method 'euler' needs dt (a fixed step in mechanical time)")
        if self.dt_min >= self.dt_max:
            raise ValueError("dt_min must be smaller than dt_max")
        return self


class Relaxed(Strict):
    """Relaxation test: the elastic energy changed by at most ``rtol`` (relative) for
    ``window`` consecutive accepted steps."""

    rtol: Float = Field(1e-6, ge=1e-15, le=1.0, description="relative energy change per "
                        "accepted step (dimensionless; 1e-15 to 1: below is round-off)")
    window: Int = Field(1000, ge=1, le=10**9, description="consecutive accepted steps within "
                        "rtol (steps; 1 to 1e9)")


class Until(Strict):
    """Stop conditions; the stage ends at the first one met."""

    t: PosFloat | None = Field(None, description="mechanical time spent in this stage "
                               "(mu0/sigma0)")
    t_star: PosFloat | None = Field(None, description="coarsening age t* reached (t*, counted "
                                    "from t_gas, when gas exchange began); only in a stage "
                                    "that exchanges gas")
    n_below: Int | None = Field(None, ge=1, description="stop when the number of bubbles N "
                                "drops below this (bubbles)")
    relaxed: Relaxed | None = Field(None, description="stop when the elastic energy has "
                                    "relaxed (rtol, window)")
    steps: Int | None = Field(None, ge=1, description="accepted integration steps in this "
                              "stage (steps)")

    @model_validator(mode="after")
    def _something(self):
        if all(v is None for v in (self.t, self.t_star, self.n_below, self.relaxed, self.steps)):
            raise ValueError(
                "give at least one stop condition (t, t_star, n_below, relaxed, steps)"
            )
        return self


EffectName = Literal[tuple(REGISTRY)]  # type: ignore[valid-type]

#: what the scene schema publishes about each effect (the dashboard's builder reads it): its
#: one-line description, whether it has a parameter block (a stage field of its name, the
#: block's fields documented in its Params model), the stop reason when it ends its stage
#: itself, and the block the builder starts from when the effect is switched on
EFFECT_DOCS: dict[str, dict] = {
    name: {"description": cls.description, "params": cls.Params is not None,
           "ends_stage": cls.ends_stage, "example": cls.example}
    for name, cls in REGISTRY.items()
}
_STAGE_ENDERS = [name for name, cls in REGISTRY.items() if cls.ends_stage]

_effect_param_fields: dict[str, Any] = {
    name: (cls.Params | None, Field(None, description=(
        f"parameters of the {name} effect ({cls.description}); allowed only if the stage "
        f"lists {name}")))
    for name, cls in REGISTRY.items()
    if getattr(cls, "Params", None)
}


class StageIntegrator(Strict):
    """A stage's own integration method; its parameters are the scene's ``integrator``
    block."""

    method: Literal["pc2", "euler", "quasistatic"] = Field(
        description="this stage's integrator: 'pc2', 'euler' (needs integrator.dt) or "
        "'quasistatic' (only for elastic with gas_film and/or gas_bulk)")


class _StageBase(Strict):
    integrator: StageIntegrator | None = Field(
        None, description="this stage's integration method instead of the scene's "
        "integrator.method, or null")
    effects: list[EffectName] = Field(  # type: ignore[valid-type]
        min_length=1, description="the effects this stage runs, distinct names (the others "
        "cost nothing)", json_schema_extra={"x-effects": EFFECT_DOCS})
    until: Until | None = Field(None, description="stop conditions, the first met ends the "
                                "stage; required unless an effect ends the stage itself")

    @model_validator(mode="after")
    def _effects_and_params(self):
        if len(set(self.effects)) != len(self.effects):
            raise ValueError("effects: an effect is listed twice")
        for name in _effect_param_fields:
            block = getattr(self, name)
            if block is not None and name not in self.effects:
                raise ValueError(f"{name}: parameters given but '{name}' is not in effects")
            if block is None and name in self.effects:
                try:  # an effect whose parameters all have defaults may omit its block
                    setattr(self, name, REGISTRY[name].Params())
                except ValidationError:
                    raise ValueError(f"{name}: parameters missing for '{name}'") from None
        ends_itself = any(REGISTRY[e].ends_stage for e in self.effects)
        if self.until is None and not ends_itself:
            raise ValueError(
                f"until: a stage without {' or '.join(_STAGE_ENDERS) or 'an effect that ends it'}"
                " needs a stop condition")
        u = self.until
        gas = any(getattr(REGISTRY[e], "exchanges_gas", False) for e in self.effects)
        if (u is not None and u.t_star is not None and not gas and not ends_itself
                and all(v is None for v in (u.t, u.n_below, u.relaxed, u.steps))):
            raise ValueError(
                "until.t_star: this stage exchanges no gas, so t* does not advance in it and "
                "the stage would never end; add gas_film or gas_bulk, or stop it by t, steps, "
                "relaxed or n_below")
        return self


Stage = create_model("Stage", __base__=_StageBase, **_effect_param_fields)
Stage.__doc__ = "One stage: the effects it runs, their parameters, and when it stops."


class OmegaGrid(Strict):
    """Log-spaced angular frequencies (1/mechanical time)."""

    min: Float = Field(1e-5, ge=1e-12, le=1e12, description="lowest angular frequency "
                       "(1/mechanical time; 1e-12 to 1e12)")
    max: Float = Field(10.0, ge=1e-12, le=1e12, description="highest angular frequency "
                       "(1/mechanical time; 1e-12 to 1e12), above min")
    points: Int = Field(40, ge=2, le=2000, description="number of log-spaced frequencies "
                        "(2 to 2000)")

    @model_validator(mode="after")
    def _order(self):
        if self.min >= self.max:
            raise ValueError("min must be below max")
        return self


class GStarProbe(Strict):
    """G*(omega) spectra during the run (docs/model.md §4); moduli in F0/length^(D-1)."""

    at_t_star: list[Annotated[Float, Field(ge=0)]] = Field(
        min_length=1, max_length=1000, description="coarsening ages t* at which to take a "
        "spectrum (t*, each >= 0; 1 to 1000 of them)")
    damping: Literal["contact", "mean_field"] = Field(
        "contact", description="damping model: 'contact' (drag on relative velocities of "
        "touching bubbles) or 'mean_field' (drag relative to the affine flow)")
    omega: OmegaGrid = Field(OmegaGrid(), description="the frequency grid "
                             "(1/mechanical time)")
    relax: bool = Field(
        True, description="relax a copy of the sampled state at frozen radii to a stable "
        "energy minimum (FIRE, Newton where FIRE stalls, saddle push-off) before linearising; "
        "the run continues unchanged")
    relax_ftol: Float = Field(1e-10, ge=1e-14, description="relaxation ends when the largest "
                              "net force is below relax_ftol * F0 (F0; at least 1e-14)")
    stability_check: bool = Field(
        True, description="check that the linearisation point is a stable minimum (smallest "
        "eigenvalue of the projected Hessian >= 0) and push off saddles along the unstable "
        "mode; false: force balance only")
    max_pushes: Int = Field(4, ge=0, le=20, description="at most this many push-offs from a "
                            "saddle before the spectrum is marked unconverged (number of "
                            "pushes, 0 to 20)")


class Probes(Strict):
    gstar: GStarProbe | None = Field(None, description="G*(omega) spectra during the run, or "
                                     "null for none")


class RadiusPdf(Strict):
    bins: Int = Field(40, ge=2, le=1000, description="number of bins of R/<R> on [0, 3] "
                      "(2 to 1000)")


class Output(Strict):
    series_dt_star: Float | None = Field(0.1, ge=1e-12, description="row spacing in stages "
                                         "that exchange gas (t*; at least 1e-12), or null")
    series_dt: Float | None = Field(None, ge=1e-12, description="row spacing in the other "
                                    "stages (mechanical time; at least 1e-12), or null for none")
    snapshots: Int = Field(10, ge=0, le=100_000, description="number of full states kept, "
                           "first and last included (0 to 100000)")
    radius_pdf: RadiusPdf | None = Field(None, description="a radius PDF with each snapshot, "
                                         "or null")


class Limits(Strict):
    """Bounds on the work of one run."""

    wall_s: Float | None = Field(
        None, gt=0, description="wall-time limit in seconds (counted from the start of the "
        "run or of its resume), or null for none: past it the run stops at the next chunk "
        "boundary with stop_reason 'time_limit' (ok true) after writing a checkpoint from "
        "which it can be resumed")


class Resources(Strict):
    """What a run may use of the machine; never changes a result (docs/model.md §5)."""

    threads: Int = Field(
        1, ge=1, le=1024, description="number of threads of the run's kernels (1 to 1024, at "
        "most the machine's cores where it runs; the results are bit-identical for every "
        "thread count, so this sets only the speed)")


class Scene(Strict):
    """A simulation scene (docs/model.md §5). Validate with :func:`load_scene`."""

    name: str = Field("scene", max_length=200, description="a label, copied to summary.json "
                      "(at most 200 characters)")
    seed: Int = Field(0, ge=0, lt=2**63, description="random seed of a generated state "
                      "(radii, then positions); 0 <= seed < 2^63")
    dim: Literal[2, 3] = Field(2, description="dimension D, 2 or 3 (taken from initial.box "
                               "when given)")
    n: Int = Field(100, ge=1, description="initial number of bubbles (bubbles; at least 1, at "
                   "most the configured limit; taken from initial when given)")
    phi: Float = Field(0.9, ge=1e-12, lt=1, description="target gas fraction (dimensionless, "
                       "1e-12 to below 1): where compress stages go unless they set "
                       "phi_target, and where bubbles are placed when the first stage sets no "
                       "phi_start")
    radius: Radius = Field(Radius(), description="initial radius distribution (box units)")
    initial: Initial | None = Field(None, description="an explicit initial state instead of a "
                                    "generated one, or null")
    physics: Physics = Field(Physics(), description="physical constants")
    integrator: Integrator = Field(Integrator(), description="time integration")
    stages: list[Stage] = Field(  # type: ignore[valid-type]
        default_factory=list, description="what runs, in order: each stage runs its effects "
        "until one of its stop conditions")
    probes: Probes = Field(Probes(), description="measurements during the run")
    output: Output = Field(Output(), description="output cadence")
    limits: Limits = Field(Limits(), description="bounds on the run's work (wall time)")
    resources: Resources = Field(Resources(), description="what the run may use of the "
                                 "machine (threads); results do not depend on it")

    @field_validator("n")
    @classmethod
    def _n_limit(cls, v: int, info: ValidationInfo) -> int:
        ctx = info.context or {}
        limit = int(ctx.get("max_n", max_n_limit()))
        if v > limit:
            raise ValueError(f"at most {limit} (FOAMLAB_MAX_N); got {v}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _from_initial(cls, data: Any) -> Any:
        # n, phi, dim follow an explicit initial state
        if isinstance(data, dict) and isinstance(data.get("initial"), dict):
            init = data["initial"]
            box, radii = init.get("box"), init.get("radii")
            if isinstance(box, list) and isinstance(radii, list) and radii:
                data = dict(data)
                try:
                    dim = len(box)
                    c = math.pi if dim == 2 else 4.0 * math.pi / 3.0
                    vol = math.prod(float(b) for b in box)
                    data.setdefault("n", len(radii))
                    data.setdefault("dim", dim)
                    phi = sum(c * float(r) ** dim for r in radii) / vol
                    if 0 < phi < 1:
                        data.setdefault("phi", phi)
                except (TypeError, ValueError, ZeroDivisionError, OverflowError):
                    pass
        return data

    @model_validator(mode="after")
    def _coherent(self):
        if self.initial is not None:
            if len(self.initial.box) != self.dim:
                raise ValueError(f"dim is {self.dim} but initial.box has {len(self.initial.box)}")
            if len(self.initial.radii) != self.n:
                raise ValueError(f"n is {self.n} but initial has {len(self.initial.radii)} radii")
        for k, st in enumerate(self.stages):
            _check_stage_method(k, st, self)
            gas = any(getattr(REGISTRY[e], "exchanges_gas", False) for e in st.effects)
            if gas and self.physics.epsilon <= 0:
                raise ValueError(f"stages[{k}]: gas exchange needs physics.epsilon > 0")
            for name in st.effects:
                cls = REGISTRY[name]
                if cls.placement_phi(getattr(st, name, None)) is not None and (
                        self.initial is not None or k > 0):
                    raise ValueError(
                        f"stages[{k}].{name}.{cls.placement_field}: only the first stage of a "
                        "generated state can place bubbles"
                    )
        return self

    # -- helpers ----------------------------------------------------------------------------
    def placement_phi(self) -> float:
        """Gas fraction at which generated bubbles are placed (docs/model.md §5): the first stage's
        effect that places bubbles (``Effect.placement_field``, e.g. ``compress.phi_start``),
        else ``phi``."""
        if self.stages:
            first = self.stages[0]
            for name in first.effects:
                phi = REGISTRY[name].placement_phi(getattr(first, name, None))
                if phi is not None:
                    return phi
        return self.phi


def _check_stage_method(k: int, st, scene) -> None:
    """Can stage ``k`` run the method it gets (its own, or the scene's)?"""
    from ..engine.quasistatic import quasistatic_refusal

    own = st.integrator.method if st.integrator is not None else None
    if own == "quasistatic":
        why = quasistatic_refusal(st.effects)
        if why:
            raise ValueError(f"stages[{k}].integrator.method: 'quasistatic' cannot run this "
                             f"stage: {why}")
    elif own == "euler" and scene.integrator.dt is None:
        raise ValueError(f"stages[{k}].integrator.method: 'euler' needs integrator.dt (a "
                         "fixed step in mechanical time)")
    elif own is None and scene.integrator.method == "quasistatic":
        gas = any(REGISTRY[e].exchanges_gas for e in st.effects)
        why = quasistatic_refusal(st.effects) if gas else None
        if why:
            listed = ", ".join(st.effects)
            raise ValueError(
                f"integrator.method: 'quasistatic' cannot run stages[{k}] ({listed}): {why}; "
                'give that stage "integrator": {"method": "pc2"}')


class SceneError(ValueError):
    """An invalid scene; ``errors`` lists ``(field path, reason)``."""

    def __init__(self, errors: list[tuple[str, str]]):
        self.errors = errors
        super().__init__("; ".join(f"{loc}: {msg}" for loc, msg in errors))


_FIELD_PREFIX = re.compile(r"^([a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*|\[\d+\])*): (.+)$",
                           re.S)


def format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(scene)"


_BOUND_MSG = re.compile(r"(than(?: or equal to)? )(-?\d+\.\d{5,}|-?\d{7,}(?:\.\d+)?)")


def _compact_bounds(msg: str) -> str:
    """Pydantic writes a bound in positional notation ("greater than or equal to
    0.000000000001"); a bound of many digits reads better as 1e-12."""
    return _BOUND_MSG.sub(lambda m: m.group(1) + f"{float(m.group(2)):g}", msg)


def load_scene(data: Any, *, max_n: int | None = None) -> Scene:
    """Validate a scene (dict, JSON text, or Scene); raises :class:`SceneError` naming fields."""
    if isinstance(data, Scene):
        return data
    ctx = {"max_n": max_n} if max_n is not None else None
    try:
        if isinstance(data, str | bytes):
            return Scene.model_validate_json(data, context=ctx)
        return Scene.model_validate(data, context=ctx)
    except ValidationError as exc:
        errs = []
        for e in exc.errors():
            loc = format_loc(e["loc"])
            msg = _compact_bounds(e["msg"].removeprefix("Value error, "))
            # model-level checks name their field first ("until: ..."): move it into the path
            m = _FIELD_PREFIX.match(msg)
            if m:
                sub = m.group(1)
                loc = sub if loc == "(scene)" else f"{loc}.{sub}"
                msg = m.group(2)
            errs.append((loc, msg))
        raise SceneError(errs) from None


_BOUNDS = {"ge": "minimum", "gt": "exclusiveMinimum", "le": "maximum", "lt": "exclusiveMaximum"}


def _standard_bounds(node):
    """Pydantic writes a bound on an optional or list-item ``Float``/``Int`` (a type with a
    validator of its own) under its constraint name (``ge``, ``gt``, ``le``, ``lt``); JSON
    Schema validators, the dashboard's builder among them, read ``minimum``,
    ``exclusiveMinimum``, ``maximum``, ``exclusiveMaximum``. Renamed in place, recursively."""
    if isinstance(node, dict):
        is_schema = "type" in node or "anyOf" in node or "$ref" in node
        for short, name in _BOUNDS.items():
            if is_schema and short in node and isinstance(node[short], (int, float)) \
                    and not isinstance(node[short], bool):
                node.setdefault(name, node.pop(short))
        for v in node.values():
            _standard_bounds(v)
    elif isinstance(node, list):
        for v in node:
            _standard_bounds(v)
    return node


def scene_schema() -> dict:
    """The scene's JSON Schema (draft 2020-12), as the CLI and the API publish it."""
    return _standard_bounds(Scene.model_json_schema())
