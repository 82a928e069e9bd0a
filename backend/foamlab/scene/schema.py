"""The scene: a complete, validated description of one simulation (SPEC §5).

Strict by design: unknown fields are errors (a typo must not pass silently), physical ranges
are checked, and every error names its field. ``Scene.model_json_schema()`` is what the API
publishes. Per-effect parameter blocks come from the effect registry: an effect that defines
``Params`` gets a stage field of its name (``"compress": {...}``), allowed only in stages that
list that effect.
"""

from __future__ import annotations

import math
import os
import re
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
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
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False)


PosFloat = Annotated[float, Field(gt=0)]


class Radius(Strict):
    """Initial radius distribution: Gaussian, mean ``mean``, sd ``cv * mean`` (SPEC §3)."""

    mean: PosFloat = Field(0.006, description="mean initial radius <R_in> (box units)")
    cv: float = Field(0.21, ge=0, le=1.0, description="coefficient of variation of radii")


class Initial(Strict):
    """An explicit initial state; n, phi and radius then come from it."""

    box: list[PosFloat] = Field(description="box side lengths [Lx, Ly(, Lz)]")
    positions: list[list[float]] = Field(description="bubble centres, [n][dim]")
    radii: list[PosFloat] = Field(description="bubble radii, [n], all > 0")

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
        return self


class Physics(Strict):
    epsilon: float = Field(1e-3, ge=0, description="coarsening rate K/<R_in>^2; t* = epsilon t")
    r_min: float = Field(0.1, gt=0, lt=1, description="removal radius in units of <R_in>")
    mu0: PosFloat = Field(1.0, description="drag coefficient (viscosity)")
    sigma0: PosFloat = Field(1.0, description="surface tension; F0 = sigma0 <R_in>")
    gas_bulk_ratio: float = Field(
        0.1, ge=0, description="K_b/K for the optional gas_bulk effect (used only if listed)"
    )


class Integrator(Strict):
    method: Literal["pc2", "euler"] = "pc2"
    tol: PosFloat = Field(1e-6, description="pc2 error tolerance in units of <R_in>")
    dt: PosFloat | None = Field(None, description="euler step (mechanical time); required there")
    dt_initial: PosFloat = Field(1e-2, description="pc2 first step")
    dt_min: PosFloat = Field(1e-10, description="pc2 step floor: the run stops below it")
    dt_max: PosFloat = Field(1e6, description="pc2 largest step")
    skin: PosFloat = Field(0.5, description="Verlet skin in units of <R_in>")

    @model_validator(mode="after")
    def _method_params(self):
        if self.method == "euler" and self.dt is None:
            raise ValueError("method 'euler' needs dt (a fixed step in mechanical time)")
        if self.dt_min >= self.dt_max:
            raise ValueError("dt_min must be smaller than dt_max")
        return self


class Relaxed(Strict):
    rtol: PosFloat = Field(1e-6, description="relative energy change per step")
    window: int = Field(1000, ge=1, description="consecutive steps below rtol")


class Until(Strict):
    """Stop conditions; the stage ends at the first one met."""

    t: PosFloat | None = Field(None, description="mechanical time spent in this stage")
    t_star: PosFloat | None = Field(None, description="coarsening age t* (since gas began)")
    n_below: int | None = Field(None, ge=1, description="stop when N drops below this")
    relaxed: Relaxed | None = None
    steps: int | None = Field(None, ge=1, description="accepted steps in this stage")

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
    name: (cls.Params | None, None)
    for name, cls in REGISTRY.items()
    if getattr(cls, "Params", None)
}


class _StageBase(Strict):
    effects: list[EffectName] = Field(  # type: ignore[valid-type]
        min_length=1, description="effects this stage runs",
        json_schema_extra={"x-effects": EFFECT_DOCS})
    until: Until | None = None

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
        if self.until is None and not any(REGISTRY[e].ends_stage for e in self.effects):
            raise ValueError(
                f"until: a stage without {' or '.join(_STAGE_ENDERS) or 'an effect that ends it'}"
                " needs a stop condition")
        return self


Stage = create_model("Stage", __base__=_StageBase, **_effect_param_fields)
Stage.__doc__ = "One stage: the effects it runs, their parameters, and when it stops."


class OmegaGrid(Strict):
    min: PosFloat = 1e-5
    max: PosFloat = 10.0
    points: int = Field(40, ge=2, le=2000)

    @model_validator(mode="after")
    def _order(self):
        if self.min >= self.max:
            raise ValueError("min must be below max")
        return self


class GStarProbe(Strict):
    at_t_star: list[Annotated[float, Field(ge=0)]] = Field(min_length=1)
    damping: Literal["contact", "mean_field"] = "contact"
    omega: OmegaGrid = OmegaGrid()
    relax: bool = Field(
        True, description="relax a copy of the sampled state at frozen radii (FIRE on the "
        "elastic energy) to force balance before linearising; the run continues unchanged")
    relax_ftol: PosFloat = Field(1e-10, description="relaxation ends when the largest net "
                                 "force is below relax_ftol * F0")


class Probes(Strict):
    gstar: GStarProbe | None = None


class RadiusPdf(Strict):
    bins: int = Field(40, ge=2, le=1000)


class Output(Strict):
    series_dt_star: PosFloat | None = Field(0.1, description="row spacing in t* (gas stages)")
    series_dt: PosFloat | None = Field(None, description="row spacing in t (other stages)")
    snapshots: int = Field(10, ge=0, le=100_000)
    radius_pdf: RadiusPdf | None = None


class Scene(Strict):
    """A simulation scene (SPEC §5). Validate with :func:`load_scene`."""

    name: str = Field("scene", max_length=200)
    seed: int = Field(0, ge=0, lt=2**63)
    dim: Literal[2, 3] = 2
    n: int = Field(100, ge=1)
    phi: float = Field(0.9, gt=0, lt=1)
    radius: Radius = Radius()
    initial: Initial | None = None
    physics: Physics = Physics()
    integrator: Integrator = Integrator()
    stages: list[Stage] = Field(default_factory=list)  # type: ignore[valid-type]
    probes: Probes = Probes()
    output: Output = Output()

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
        """Gas fraction at which generated bubbles are placed (SPEC §5): the first stage's
        effect that places bubbles (``Effect.placement_field``, e.g. ``compress.phi_start``),
        else ``phi``."""
        if self.stages:
            first = self.stages[0]
            for name in first.effects:
                phi = REGISTRY[name].placement_phi(getattr(first, name, None))
                if phi is not None:
                    return phi
        return self.phi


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
            loc, msg = format_loc(e["loc"]), e["msg"].removeprefix("Value error, ")
            # model-level checks name their field first ("until: ..."): move it into the path
            m = _FIELD_PREFIX.match(msg)
            if m:
                sub = m.group(1)
                loc = sub if loc == "(scene)" else f"{loc}.{sub}"
                msg = m.group(2)
            errs.append((loc, msg))
        raise SceneError(errs) from None


def scene_schema() -> dict:
    return Scene.model_json_schema()
