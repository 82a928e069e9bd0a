"""Shear effect: Lees–Edwards boundaries driven by a strain schedule, drag relative to the flow.

docs/model.md §1 (beyond the paper): the cell is sheared by the Lees–Edwards strain ``gamma(t)`` —
the
box tilt, so that crossing the y boundary shifts x by ``tilt * Ly`` — and every bubble is
dragged relative to the affine background flow ``v_bg = gamma_dot(t) * y * e_x`` (flow along x,
gradient along y, vorticity along z in 3D). With the elastic effect this is Durian's mean-field
drag, ``mu0 (v_i - v_bg(x_i)) = sum_j F_ij`` (Durian, PRL 75, 4780 (1995),
doi:10.1103/PhysRevLett.75.4780; Lees & Edwards, J. Phys. C 5, 1921 (1972),
doi:10.1088/0022-3719/5/15/006). The affine flow then dissipates nothing, so the measured
virial ``shear_stress`` is the whole stress of the model: it is what the linear-response
``damping="mean_field"`` G*(omega) of :mod:`foamlab.engine.rheology` predicts.

Schedules, with ``t0`` the stage start and ``gamma_start`` the tilt the stage starts from:

- steady: ``gamma(t) = gamma_start + rate (t - t0)``;
- oscillatory: ``gamma(t) = gamma_start + gamma0 sin(omega (t - t0))``.

The tilt is kept in ``[-Lx/(2 Ly), Lx/(2 Ly))``: a tilt and that tilt ± Lx/Ly describe the same
periodic lattice, so forces are unchanged by the wrap; the pair list sees the jump as a large
box deformation and rebuilds (:meth:`foamlab.engine.neighbors.PairList.is_valid`). The
accumulated strain is ``gamma(t)``; snapshots report the wrapped tilt.

Positions move with ``dx_i/dt += gamma_dot(t) y_i e_x`` using the (unwrapped) y of the state;
the image of a bubble one box up moves faster by ``gamma_dot Ly``, which is exactly the rate
of the Lees–Edwards offset, so separations stay consistent between pair-list rebuilds.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .base import Effect, Evaluation


class ShearParams(BaseModel):
    """Scene block ``"shear": {...}`` of a stage listing ``shear``; exactly one mode.

    - steady: ``{"rate": gamma_dot}`` — strain rate in 1/(mechanical time), non-zero, either
      sign: ``gamma(t) = gamma_start + rate (t - t0)``;
    - oscillatory: ``{"gamma0": amplitude, "omega": angular frequency}`` — ``gamma0``
      dimensionless strain, non-zero (its sign picks the first direction; ``-gamma0`` is the
      same oscillation half a period later), ``omega > 0`` in 1/(mechanical time):
      ``gamma(t) = gamma_start + gamma0 sin(omega (t - t0))``.

    ``t0`` is the time the stage starts and ``gamma_start`` the tilt it starts from (0 unless an
    earlier stage sheared).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    rate: float | None = Field(
        None, ge=-1e12, le=1e12, description="steady shear: strain rate gamma_dot "
        "(1/mechanical time), non-zero, |rate| at most 1e12",
        json_schema_extra={"x-label": "γ̇ (1/time)"},
    )
    omega: float | None = Field(
        None, gt=0, le=1e12, description="oscillatory shear: angular frequency "
        "(1/mechanical time, at most 1e12; needs gamma0)"
    )
    # declared after omega, and validated even when absent, so that a missing or zero gamma0
    # is reported at its own field (the scene's error paths come from pydantic's locations)
    gamma0: float | None = Field(
        None, validate_default=True, ge=-1e3, le=1e3,
        description="oscillatory shear: strain amplitude (dimensionless), non-zero, |gamma0| "
        "at most 1e3 (needs omega)",
    )

    @field_validator("gamma0")
    @classmethod
    def _amplitude(cls, v, info: ValidationInfo):
        if v is None:
            if info.data.get("omega") is not None and info.data.get("rate") is None:
                raise ValueError("oscillatory shear needs gamma0 with omega")
        elif v == 0.0:
            raise ValueError("must be non-zero (leave 'shear' out for no shear)")
        return v

    @model_validator(mode="after")
    def _one_mode(self):
        if self.rate is not None:
            if self.gamma0 is not None or self.omega is not None:
                raise ValueError(
                    "rate: give either rate (steady shear) or gamma0 and omega (oscillatory), "
                    "not both"
                )
            if self.rate == 0.0:
                raise ValueError("rate: must be non-zero (leave 'shear' out for no shear)")
        elif self.gamma0 is None and self.omega is None:
            raise ValueError(
                "give either rate (steady shear) or gamma0 and omega (oscillatory shear)"
            )
        elif self.omega is None:
            raise ValueError("omega: oscillatory shear needs omega with gamma0")
        return self

    @property
    def steady(self) -> bool:
        return self.rate is not None


def wrap_tilt(tilt: float, box: np.ndarray) -> float:
    """The equivalent Lees–Edwards tilt in ``[-Lx/(2 Ly), Lx/(2 Ly))``."""
    period = float(box[0]) / float(box[1])
    return tilt - period * math.floor(tilt / period + 0.5)


class Shear(Effect):
    """Lees–Edwards strain schedule (box tilt) plus the affine background flow; see module doc.

    Params: :class:`ShearParams`. Anchors (:meth:`start`): ``t0`` and ``gamma_start``.
    """

    name = "shear"
    description = ("Lees-Edwards shear, steady (rate) or oscillatory (gamma0, omega); bubbles "
                   "are dragged relative to the affine flow")
    Params = ShearParams
    example = {"rate": 1e-4}
    adds_flow = True
    deforms_box = True

    def __init__(self, consts, params=None):
        if params is None:
            raise ValueError(
                "shear: parameters missing: give {'rate': ...} or {'gamma0': ..., 'omega': ...}"
            )
        super().__init__(consts, params)
        self.t0 = 0.0
        self.gamma_start = 0.0

    def start(self, t0, box, tilt, state) -> None:
        self.t0 = float(t0)
        self.gamma_start = float(tilt)

    def state_dict(self) -> dict:
        return {"shear_anchor": np.array([self.t0, self.gamma_start])}

    def load_state_dict(self, d: dict) -> None:
        self.t0, self.gamma_start = (float(v) for v in d["shear_anchor"])

    def strain(self, t: float) -> float:
        """Accumulated strain gamma(t) (not wrapped)."""
        p = self.params
        tau = t - self.t0
        if p.steady:
            return self.gamma_start + p.rate * tau
        return self.gamma_start + p.gamma0 * math.sin(p.omega * tau)

    def strain_rate(self, t: float) -> float:
        """gamma_dot(t) in 1/(mechanical time)."""
        p = self.params
        if p.steady:
            return p.rate
        return p.gamma0 * p.omega * math.cos(p.omega * (t - self.t0))

    def box_at(self, t, box, tilt):
        return box, wrap_tilt(self.strain(t), box)

    def add_flow(self, ev: Evaluation, v) -> None:
        v[:, 0] += self.strain_rate(ev.t) * ev.x[:, 1]

