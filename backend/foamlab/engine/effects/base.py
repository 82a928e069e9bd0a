"""What an effect is, and the evaluation context handed to it.

An effect contributes to the equations of motion of a stage: forces ``F`` [n, dim], a
background velocity ``v_bg`` [n, dim], gas-volume rates ``dV/dt`` [n], and/or a schedule for
the box (side lengths and Lees–Edwards tilt as functions of time). The stage's dynamics
(:mod:`foamlab.engine.dynamics`) applies the mobility once, ``dx/dt = F/mu0 + v_bg``. A stage
builds its equations from the effects it lists and nothing else (docs/model.md §5), like HOOMD's
``forces=[...]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True)
class Constants:
    """Scene-wide physical constants (docs/model.md §1), in box units and mechanical time.

    ``f0 = sigma0 <R_in>`` force scale, ``mu0`` drag coefficient, ``K = epsilon <R_in>^2``
    film permeability, ``r_in = <R_in>``.
    """

    dim: int
    r_in: float
    f0: float
    mu0: float
    epsilon: float
    k_film: float
    r_min: float
    gas_bulk_ratio: float


@dataclass
class Evaluation:
    """The state one right-hand-side evaluation sees (arrays are not to be modified).

    ``x`` [n, dim], ``rad`` [n], ``box`` [dim], ``tilt``; the pair list ``pi, pj`` [p] and image
    vectors ``m`` [p, dim] (see :mod:`foamlab.engine.neighbors`). Effects may leave results
    (``energy``) for observers.
    """

    t: float
    x: np.ndarray
    rad: np.ndarray
    box: np.ndarray
    tilt: float
    pi: np.ndarray
    pj: np.ndarray
    m: np.ndarray
    pairs: Any = None
    energy: float = 0.0
    _geom: Any = None
    #: no other effect of this evaluation reads the pair geometry (set by the stage's
    #: dynamics): an effect may then compute it on the fly instead of storing it
    sole_pair_user: bool = False
    #: the stage's pair effects are exactly elastic and gas_film (set by the stage's
    #: dynamics, with the volume rates already zeroed): the film's permeability K, and
    #: the volume-rate array the elastic pass may add the film fluxes to in the same pass
    #: over the pairs; ``film_done`` tells the film effect it was done
    film_k: float | None = None
    film_dv: Any = None
    film_done: bool = False

    def geometry(self):
        """(r_ij [p, dim], d [p], s = R_i + R_j [p]) of the listed pairs, computed once per
        evaluation (shared by the effects that need it)."""
        if self._geom is None:
            self._geom = self.pairs.geometry(self.x, self.rad, self.box, self.tilt)
        return self._geom


class Effect:
    """Base class: subclasses set the class flags and implement what they declare.

    Flags: ``adds_forces`` (implements :meth:`add_forces`), ``adds_flow`` (implements
    :meth:`add_flow`, a background velocity), ``moves_volumes`` (implements
    :meth:`add_volume_rates`), ``deforms_box`` (implements :meth:`box_at`), ``needs_pairs``
    (reads the pair list), ``exchanges_gas`` (counts for the coarsening clock t*),
    ``ends_stage`` (the stop reason when the effect ends its stage itself at
    :meth:`end_time`; such a stage needs no ``until``).
    """

    name: ClassVar[str] = ""
    #: one line for the scene schema and the dashboard's builder
    description: ClassVar[str] = ""
    adds_forces: ClassVar[bool] = False
    adds_flow: ClassVar[bool] = False
    moves_volumes: ClassVar[bool] = False
    deforms_box: ClassVar[bool] = False
    needs_pairs: ClassVar[bool] = False
    exchanges_gas: ClassVar[bool] = False
    ends_stage: ClassVar[str | None] = None
    #: a pydantic model for the effect's scene block, or None when it takes no parameters
    Params: ClassVar[Any] = None
    #: the field of ``Params`` that, in a scene's first stage, sets the gas fraction at which
    #: generated bubbles are placed (None: the effect does not place bubbles)
    placement_field: ClassVar[str | None] = None
    #: the parameter block a scene editor starts from when the effect is switched on
    example: ClassVar[dict | None] = None

    def __init__(self, consts: Constants, params: Any = None):
        self.consts = consts
        self.params = params

    @classmethod
    def resolve_params(cls, params: Any, scene: Any) -> Any:
        """The parameters to run with, given the scene (defaults that depend on it)."""
        return params

    @classmethod
    def placement_phi(cls, params: Any) -> float | None:
        """The placement gas fraction this effect's block asks for, or None."""
        if cls.placement_field is None or params is None:
            return None
        return getattr(params, cls.placement_field)

    def start(self, t0: float, box: np.ndarray, tilt: float, state: Any) -> None:
        """Called once when the stage begins (box schedules anchor here)."""

    def box_at(self, t: float, box: np.ndarray, tilt: float) -> tuple[np.ndarray, float]:
        """Box side lengths and tilt at time t (deforming effects only)."""
        return box, tilt

    def state_dict(self) -> dict:
        """Anchors set by :meth:`start`, for checkpoints (arrays or floats)."""
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass

    def end_time(self) -> float:
        """The time at which the effect ends the stage (effects with ``ends_stage``)."""
        raise NotImplementedError

    def add_forces(self, ev: Evaluation, out: np.ndarray, drag: float) -> None:
        """Accumulate this effect's forces divided by ``drag`` into out [n, dim]: the stage's
        dynamics passes the drag coefficient ``mu0`` (overdamped velocities F/mu0); 1 gives the
        forces."""
        raise NotImplementedError

    def add_flow(self, ev: Evaluation, v: np.ndarray) -> None:
        """Accumulate this effect's background velocity into v [n, dim]."""
        raise NotImplementedError

    def add_volume_rates(self, ev: Evaluation, dv: np.ndarray) -> None:
        """Accumulate this effect's gas-volume rates into dv [n]."""
        raise NotImplementedError
