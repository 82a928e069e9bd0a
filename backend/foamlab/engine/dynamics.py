"""A stage's right-hand side, composed from the effects it lists and nothing else.

``StageDynamics.rates(t, x, vol)`` returns ``(dx/dt, dV/dt)``; components no effect moves are
never touched (a gas-only stage leaves positions bit-for-bit unchanged and never calls the
force kernel; an elastic-only stage never computes a contact area). The Python loop over
effects costs a few microseconds per evaluation (measured in benchmarks/), small next to the
pair kernels at the sizes that matter.
"""

from __future__ import annotations

import numpy as np

from .effects import Effect, Evaluation
from .neighbors import PairList


class StageDynamics:
    """The equations of motion of one stage.

    Parameters: ``effects`` (instantiated, in the order listed), ``pairs`` (the shared
    :class:`PairList`), ``dim``, ``n``.
    """

    def __init__(self, effects: list[Effect], pairs: PairList):
        self.effects = effects
        self.pairs = pairs
        self.moves_positions = any(e.moves_positions for e in effects)
        self.moves_volumes = any(e.moves_volumes for e in effects)
        self.needs_pairs = any(e.needs_pairs for e in effects)
        self.deformers = [e for e in effects if e.deforms_box]
        self.exchanges_gas = any(e.exchanges_gas for e in effects)
        self.n_evaluations = 0
        self.last = None  # the last Evaluation (energy of the last state seen)

    def start(self, t0: float, state) -> None:
        for e in self.effects:
            e.start(t0, state.box, state.tilt, state)

    def end_time(self) -> float | None:
        ends = [e.end_time() for e in self.effects if e.end_time() is not None]
        return min(ends) if ends else None

    def box_at(self, t: float, box: np.ndarray, tilt: float) -> tuple[np.ndarray, float]:
        for e in self.deformers:
            box, tilt = e.box_at(t, box, tilt)
        return box, tilt

    def evaluate(self, t, x, rad, box, tilt, dx, dv, check_pairs: bool = True) -> Evaluation:
        """Fill dx [n, dim] and dv [n] (zeroed here if moved) at state (t, x, rad).

        ``check_pairs=False`` when the caller has just made the pair list valid for x."""
        box, tilt = self.box_at(t, box, tilt)
        pl = self.pairs
        if self.needs_pairs and check_pairs:
            pl.ensure(x, rad, box, tilt)
        ev = Evaluation(t, x, rad, box, tilt, pl.pi, pl.pj, pl.m, pl)
        if self.moves_positions:
            dx[:] = 0.0
        if self.moves_volumes:
            dv[:] = 0.0
        for e in self.effects:
            e.add_rates(ev, dx, dv)
        self.n_evaluations += 1
        self.last = ev
        return ev
