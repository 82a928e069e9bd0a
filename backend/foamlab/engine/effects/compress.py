"""Compress effect: affine rescaling of the box at constant side speed to a target phi.

docs/model.md §1/§5: the box side ``Lx`` changes at ``|dLx/dt| = rate * <R_in>`` (other sides in
proportion), positions follow the affine flow ``dx_k/dt = (dL_k/dt / L_k) x_k``; radii are
unchanged. The stage ends when phi reaches the target (HOOMD's box-resize updater with a
``Ramp`` was the model).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..geometry import volume_of
from .base import Effect, Evaluation


class CompressParams(BaseModel):
    """Scene block ``"compress": {...}`` of a stage listing ``compress``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    phi_start: float | None = Field(
        None, ge=1e-12, lt=1, description="place the generated bubbles at this gas fraction "
        "first (dimensionless, 1e-12 to below 1; first stage of a generated state only)"
    )
    phi_target: float | None = Field(None, ge=1e-12, lt=1, description="gas fraction at "
                                     "which the stage ends (dimensionless, 1e-12 to below 1; "
                                     "default: the scene's phi)")
    rate: float = Field(0.01, ge=1e-9, le=1e9, description="speed of the box side |dL_x/dt| "
                        "(<R_in> per mechanical time; 1e-9 to 1e9)",
                        json_schema_extra={"x-label": "rate (⟨R_in⟩ per μ₀/σ₀)"})


class Compress(Effect):
    """Params: ``phi_target`` (float) and ``rate`` (box-side speed in <R_in> per time unit)."""

    name = "compress"
    description = ("affine rescaling of the box at constant side speed to a target phi; the "
                   "stage ends when it is reached")
    Params = CompressParams
    adds_flow = True
    deforms_box = True
    ends_stage = "compressed"
    placement_field = "phi_start"
    example = {"rate": 0.01}

    @classmethod
    def resolve_params(cls, params, scene):
        """``phi_target`` defaults to the scene's ``phi``."""
        if params.phi_target is not None:
            return params
        return params.model_copy(update={"phi_target": scene.phi})

    def start(self, t0, box, tilt, state) -> None:
        dim = self.consts.dim
        total = float(volume_of(state.rad, dim).sum())
        phi_now = total / float(np.prod(box))
        self.t0 = t0
        self.box0 = np.array(box, dtype=np.float64)
        scale_target = (phi_now / self.params.phi_target) ** (1.0 / dim)
        self.lx_target = self.box0[0] * scale_target
        speed = self.params.rate * self.consts.r_in
        self.sign = -1.0 if self.lx_target < self.box0[0] else 1.0
        self.speed = speed
        self.duration = abs(self.lx_target - self.box0[0]) / speed

    def state_dict(self) -> dict:
        return {"compress_anchor": np.array([self.t0, self.lx_target, self.sign, self.speed,
                                             self.duration]), "compress_box0": self.box0}

    def load_state_dict(self, d: dict) -> None:
        a = d["compress_anchor"]
        self.t0, self.lx_target, self.sign, self.speed, self.duration = (float(v) for v in a)
        self.box0 = np.array(d["compress_box0"])

    def _scale(self, t: float) -> float:
        tau = min(max(t - self.t0, 0.0), self.duration)
        if tau >= self.duration:
            return self.lx_target / self.box0[0]
        return (self.box0[0] + self.sign * self.speed * tau) / self.box0[0]

    def box_at(self, t, box, tilt):
        return self.box0 * self._scale(t), tilt

    def end_time(self) -> float:
        return self.t0 + self.duration

    def add_flow(self, ev: Evaluation, v) -> None:
        if ev.t - self.t0 >= self.duration:
            return
        rate = self.sign * self.speed / (self.box0[0] * self._scale(ev.t))
        v += rate * ev.x
