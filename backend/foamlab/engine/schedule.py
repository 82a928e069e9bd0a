"""When a run writes: series rows, snapshots and G* probes (docs/model.md §2, §4).

Output times never shorten a step: an output is due at the first accepted state at or after
its nominal time, so the trajectory does not depend on the cadence. Series rows fall on
multiples of ``output.series_dt_star`` in t* in gas-exchanging stages and of
``output.series_dt`` in t in the others (:func:`next_multiple`); snapshots: the first and
the last state, and the others spread evenly over the gas-exchanging stages in t*
(:func:`snapshot_progress`; over the run's progress in a scene without gas exchange); probes
at the requested t*.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from .effects import REGISTRY


def next_multiple(value: float, spacing: float) -> float:
    """The first multiple of ``spacing`` strictly after ``value`` (inf past the float range)."""
    q = value / spacing
    if not math.isfinite(q):
        return math.inf
    return (math.floor(q) + 1) * spacing


@dataclass
class OutputSchedule:
    """Next nominal output times; ``series_dt``, ``series_dt_star`` and ``snapshots`` from the
    scene's ``output`` block, the rest is state (``snap_next``: index of the next snapshot,
    due when :func:`snapshot_progress` reaches ``snap_next / (snapshots - 1)``)."""

    series_dt: float | None
    series_dt_star: float | None
    snapshots: int
    next_row_t: float = math.inf
    next_row_ts: float = math.inf
    snap_next: int = 1

    @classmethod
    def of(cls, output) -> OutputSchedule:
        return cls(output.series_dt, output.series_dt_star, output.snapshots)

    def start_stage(self, exchanges_gas: bool, t: float, t_star: float) -> None:
        """Rows of a new stage: by t* where gas is exchanged, else by t (if asked for)."""
        self.next_row_t = math.inf
        self.next_row_ts = math.inf
        if exchanges_gas and self.series_dt_star:
            self.next_row_ts = next_multiple(t_star, self.series_dt_star)
        elif not exchanges_gas and self.series_dt:
            self.next_row_t = next_multiple(t, self.series_dt)

    def row_due(self, t: float, t_star: float) -> bool:
        return t_star >= self.next_row_ts or t >= self.next_row_t

    def row_written(self, t: float, t_star: float) -> None:
        if self.next_row_ts < math.inf:
            self.next_row_ts = next_multiple(t_star, self.series_dt_star)
        if self.next_row_t < math.inf:
            self.next_row_t = next_multiple(t, self.series_dt)

    def snapshots_left(self) -> bool:
        """Are intermediate snapshots still to come (else :meth:`snapshot_due` is false,
        whatever the progress: the caller need not measure it)?"""
        n = self.snapshots
        return n >= 3 and self.snap_next < n - 1

    def snapshot_due(self, progress: float) -> bool:
        """An intermediate snapshot (the first and last are written at the ends)?
        ``progress`` is :func:`snapshot_progress`."""
        return self.snapshots_left() and progress >= self.snap_next / (self.snapshots - 1)

    def snapshot_written(self) -> None:
        self.snap_next += 1

    def state_dict(self) -> dict:
        return {"next_row_t": self.next_row_t, "next_row_ts": self.next_row_ts,
                "snap_next": self.snap_next}

    def load_state_dict(self, d: dict) -> None:
        self.next_row_t = _float(d["next_row_t"])
        self.next_row_ts = _float(d["next_row_ts"])
        self.snap_next = int(d["snap_next"])


def gas_stages(scene) -> list[int]:
    """Indices of the scene's stages that exchange gas (advance t*)."""
    return [k for k, st in enumerate(scene.stages)
            if any(REGISTRY[name].exchanges_gas for name in st.effects if name in REGISTRY)]


def gas_stage_fraction(clock, until, n: int, t_star, dim: int) -> float | None:
    """Fraction of a running gas stage done, measured in t*.

    Where the stage ends at a known time (``clock.t_end``), the fraction of that t* span; where
    it ends when N falls below ``until.n_below``, the fraction of the way from N0 to that
    count in N^(-2/D), which grows linearly in t* while the foam coarsens self-similarly
    (<R>^2 proportional to t*, N proportional to <R>^-D); the further of the two. A stage that
    ends by neither (steps, relaxation) uses its own progress. ``t_star(t)`` is the run's
    coarsening clock.
    """
    parts = []
    ts0 = t_star(clock.t0)
    if clock.t_end < math.inf and clock.t_end > clock.t0:
        span = t_star(clock.t_end) - ts0
        if span > 0:
            parts.append((t_star() - ts0) / span)
    nb = until.n_below if until is not None else None
    if nb is not None and clock.n0 > nb and nb >= 1:
        a = 2.0 / dim
        lo, hi = clock.n0 ** -a, nb ** -a
        parts.append((max(n, 1) ** -a - lo) / (hi - lo))
    if not parts:
        return None
    return min(max(max(parts), 0.0), 1.0)


def snapshot_progress(sim) -> float:
    """What spaces the intermediate snapshots of a run (``sim``: a running
    :class:`~foamlab.engine.simulation.Simulation`), in [0, 1].

    In a scene with gas-exchanging stages: the mean over those stages of each one's fraction
    done in t* (:func:`gas_stage_fraction`; 0 before the first, 1 after the last), so the
    snapshots between the first and the last state fall evenly over the coarsening, not on
    the preparation. In a scene without gas exchange: the run's progress
    (``sim.overall_progress()``).
    """
    gas = sim.gas_stage_indices
    if not gas:
        return sim.overall_progress()
    k = sim.stage_index
    done = sum(1 for g in gas if g < k)
    frac = 0.0
    if k in gas and sim.clock is not None:
        until = sim.scene.stages[k].until
        frac = gas_stage_fraction(sim.clock, until, sim.state.n, sim.t_star, sim.scene.dim)
        if frac is None:
            frac = sim.clock.progress(sim.state, until)
    return (done + frac) / len(gas)


@dataclass
class ProbeSchedule:
    """Requested G* probe times (t*, sorted) and how many were taken."""

    targets: list[float] = field(default_factory=list)
    taken: int = 0

    def due(self, t_star: float | None) -> list[float]:
        """Targets reached at coarsening age ``t_star`` (None before gas exchange began),
        marked taken."""
        out = []
        while self.taken < len(self.targets) and t_star is not None and \
                t_star >= self.targets[self.taken]:
            out.append(self.targets[self.taken])
            self.taken += 1
        return out

    def at_zero(self) -> list[float]:
        """Targets t* = 0 left untaken (a scene without gas exchange measures its final
        state), marked taken."""
        out = []
        while self.taken < len(self.targets) and self.targets[self.taken] == 0.0:
            out.append(0.0)
            self.taken += 1
        return out

    def as_dict(self) -> dict:
        return asdict(self)


def _float(v) -> float:
    return math.inf if v is None else float(v)
