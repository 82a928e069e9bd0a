"""The parameters of a work–precision study: one model, used by :func:`.study.run_study`,
``foamlab accuracy`` and ``POST /api/accuracy`` alike, so every rule is written once.

Ranges: tolerances (units of <R_in>) in (0, 1); euler steps (mechanical time mu0/sigma0) in
(0, 1000]; coarsening rates epsilon in (0, 1]; values of a list distinct; the reference
tolerance tighter than every tolerance of the ladder (a reference looser than a compared run
would measure the reference's error, not the run's); epsilons either absent or at least two
(compared with the quasistatic run, or with the smallest; two at least, for the observed
order). The list lengths are bounded so that one request cannot
queue hours of work by accident.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
)
from pydantic_core import PydanticCustomError

DEFAULT_TOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
DEFAULT_DTS = (0.3, 0.1, 0.03, 0.01)
DEFAULT_REF_TOL = 1e-10
MAX_TOLS = 12
MAX_DTS = 12
MAX_EPSILONS = 8


def _within(hi: float, closed: bool):
    """A check that a number lies in (0, hi) or (0, hi] (and is finite)."""
    text = f"(0, {hi:g}{']' if closed else ')'}"

    def check(v: float) -> float:
        if not (math.isfinite(v) and v > 0.0 and (v <= hi if closed else v < hi)):
            raise PydanticCustomError("value_range", "must be a number in {range}",
                                      {"range": text})
        return v

    return AfterValidator(check)


Tolerance = Annotated[float, _within(1.0, closed=False)]
StepSize = Annotated[float, _within(1000.0, closed=True)]
Epsilon = Annotated[float, _within(1.0, closed=True)]


class StudyParamsError(ValueError):
    """Invalid study parameters; ``errors`` lists ``(field, reason)`` (``tols[1]``, ...)."""

    def __init__(self, errors: list[tuple[str, str]]):
        self.errors = errors
        super().__init__("; ".join(f"{f}: {m}" for f, m in errors))


def error_pairs(exc: ValidationError, empty: str = "(params)") -> list[tuple[str, str]]:
    """``(field, reason)`` pairs of a validation error, fields as ``tols[1]``."""
    out = []
    for e in exc.errors():
        field = ""
        for part in e["loc"]:
            field += f"[{part}]" if isinstance(part, int) else ("." if field else "") + str(part)
        out.append((field or empty, e["msg"]))
    return out


class StudyParams(BaseModel):
    """What a study runs: the reference (pc2 at ``ref_tol``), pc2 at each of ``tols``, euler at
    each of ``dts``, and pc2 at each of ``epsilons`` (optional); ``prepare`` says whether the
    preparation stages run once (``shared``) or in every run (``each``)."""

    model_config = ConfigDict(extra="forbid")

    tols: list[Tolerance] = Field(list(DEFAULT_TOLS), min_length=1, max_length=MAX_TOLS,
                                  description="pc2 tolerances (units of <R_in>), each in (0, 1)")
    dts: list[StepSize] = Field(list(DEFAULT_DTS), max_length=MAX_DTS,
                                description="euler step sizes (mechanical time mu0/sigma0), "
                                            "each in (0, 1000]; may be empty")
    ref_tol: Tolerance = Field(DEFAULT_REF_TOL, description="reference pc2 tolerance, tighter "
                                                            "than every value of tols")
    epsilons: list[Epsilon] | None = Field(None, max_length=MAX_EPSILONS,
                                           description="coarsening rates compared with the "
                                                       "quasistatic limit; optional")
    prepare: Literal["shared", "each"] = Field("shared", description="run the preparation "
                                               "stages once ('shared') or in every run")
    epsilon_reference: Literal["quasistatic", "smallest"] = Field(
        "quasistatic", description="what the epsilon runs are compared with: the quasistatic "
        "run (the epsilon -> 0 limit, integrator.method 'quasistatic' at the epsilon runs' "
        "tolerance; a 'quasistatic' row) or the run at the smallest epsilon")

    @field_validator("tols", "dts", "epsilons")
    @classmethod
    def _distinct(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(set(v)) != len(v):
            raise PydanticCustomError("distinct", "values must be distinct")
        return v

    @field_validator("epsilons")
    @classmethod
    def _two_or_none(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(v) == 1:
            raise PydanticCustomError("too_short", "give at least two values (the observed "
                                                   "order in epsilon needs two), or leave it "
                                                   "out")
        return v

    @field_validator("ref_tol")
    @classmethod
    def _tighter(cls, v: float, info: ValidationInfo) -> float:
        tols = info.data.get("tols")  # absent when tols itself is invalid
        if tols and v >= min(tols):
            raise PydanticCustomError("ref_tol_tighter",
                                      "must be tighter (smaller) than every value of tols")
        return v

    @classmethod
    def parse(cls, data: dict, *, strict: bool = False) -> StudyParams:
        """Validate ``data``; raises :class:`StudyParamsError` naming every bad field.
        ``strict`` (JSON bodies) refuses strings for numbers and booleans for anything."""
        try:
            return cls.model_validate(data, strict=strict)
        except ValidationError as exc:
            raise StudyParamsError(error_pairs(exc)) from None
