"""A stage's clock: when it began, when it must end, its counters, its stop conditions.

:class:`StageClock` is a plain dataclass (serialised as a dict of floats and ints into
checkpoints, :mod:`foamlab.engine.checkpoint`). Stop conditions, in the order they are tested
(the first met names the stop reason): the stage's end time (``until.t``, ``until.t_star`` or an
effect that ends the stage itself, :attr:`Effect.ends_stage`, whichever is earliest),
``n_below``, ``steps``, ``relaxed`` (the energy changed by less than ``rtol`` relative for
``window`` consecutive accepted steps, or is below ``1e-16 N F0 <R_in>``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass
class StageClock:
    """Anchors and counters of the running stage (times in mechanical units).

    ``t0``/``n0`` time and bubble count at the start, ``t_end`` the end time (inf: none) and
    ``t_end_reason`` its stop reason, ``steps`` accepted steps in the stage, ``relax_count``
    consecutive steps within ``until.relaxed.rtol``, ``e_prev`` the previous step's energy;
    ``builds0``, ``acc0``, ``rej0`` the run's pair builds and accepted/rejected steps at the
    start (for the stage report).
    """

    t0: float
    n0: int
    t_end: float
    t_end_reason: str | None
    steps: int = 0
    relax_count: int = 0
    e_prev: float | None = None
    builds0: int = 0
    acc0: int = 0
    rej0: int = 0

    @classmethod
    def begin(cls, state, dyn, until, t_gas0: float | None, epsilon: float, *, builds: int,
              stats) -> StageClock:
        """The clock of a stage starting at ``state`` (its dynamics already started)."""
        t_end, reason = math.inf, None
        end = dyn.stage_end()
        if end is not None:
            t_end, reason = end
        if until is not None and until.t is not None and state.t + until.t < t_end:
            t_end, reason = state.t + until.t, "t"
        if until is not None and until.t_star is not None and dyn.exchanges_gas:
            te = t_gas0 + until.t_star / epsilon
            if te < t_end:
                t_end, reason = max(te, state.t), "t_star"
        return cls(t0=float(state.t), n0=state.n, t_end=t_end, t_end_reason=reason,
                   builds0=builds, acc0=stats.accepted, rej0=stats.rejected)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StageClock:
        return cls(**d)

    def progress(self, state, until) -> float:
        """Fraction of the stage done: the furthest of time, N, steps and relaxation window."""
        p = 0.0
        if self.t_end < math.inf and self.t_end > self.t0:
            p = max(p, (state.t - self.t0) / (self.t_end - self.t0))
        if until is not None:
            if until.n_below is not None and self.n0 > until.n_below:
                p = max(p, (self.n0 - state.n) / (self.n0 - until.n_below))
            if until.steps is not None:
                p = max(p, self.steps / until.steps)
            if until.relaxed is not None:
                p = max(p, self.relax_count / until.relaxed.window)
        return min(max(p, 0.0), 1.0)

    def stop_reason(self, state, until, energy: float, energy_floor: float) -> str | None:
        """Name of the stop condition met, or None (``energy``: of the current state)."""
        if state.t >= self.t_end:
            return self.t_end_reason
        if until is None:
            return None
        if until.n_below is not None and state.n < until.n_below:
            return "n_below"
        if until.steps is not None and self.steps >= until.steps:
            return "steps"
        # the integrator's energy is that of the current state only once the stage has taken
        # a step (before, it is 0 or left from another stage: a first-stage relax would end
        # at once)
        if until.relaxed is not None and self.steps > 0:
            if energy < energy_floor:
                return "relaxed"
            if self.relax_count >= until.relaxed.window:
                return "relaxed"
        return None

    def step_taken(self, until, energy: float) -> None:
        """Count an accepted step; track the relaxation window when the stage asks for it."""
        self.steps += 1
        if until is None or until.relaxed is None:
            return
        prev = self.e_prev
        if prev is not None and abs(energy - prev) <= until.relaxed.rtol * max(abs(prev),
                                                                               1e-300):
            self.relax_count += 1
        else:
            self.relax_count = 0
        self.e_prev = energy

    def report(self, index: int, effects, reason: str, state, stats, evaluations: int,
               builds: int) -> dict:
        """The stage's entry of the run summary."""
        return {
            "index": index, "effects": list(effects), "stop": reason,
            "t_start": float(self.t0), "t_end": float(state.t),
            "steps_accepted": stats.accepted - self.acc0,
            "steps_rejected": stats.rejected - self.rej0,
            "evaluations": evaluations, "pair_builds": builds - self.builds0,
            "n_start": self.n0, "n_end": state.n,
        }
