"""Running a scene: the loop over stages and steps, and the frame stream it yields.

:class:`Simulation` owns the state, the shared pair list and the integrator; each stage gets a
:class:`StageDynamics` built from its listed effects only, and a :class:`StageClock` with its
stop conditions (:mod:`foamlab.engine.stages`). ``Simulation.frames()`` is a generator of
:class:`Frame` objects (series rows, snapshots, G* spectra, progress, checkpoints, done); it
checks ``should_stop`` between chunks of steps, so a caller can cancel, and calls ``on_step``
after every accepted step. What is written when is :mod:`foamlab.engine.schedule`; the
checkpoint format is :mod:`foamlab.engine.checkpoint`; G* probes are
:mod:`foamlab.engine.probes`.

Loop order per accepted step (documented like HOOMD's ``Simulation.run``):
integrator step (landed on a removal crossing, if any) -> removal of vanished bubbles (gas
stages) -> stage counters -> ``on_step``
hook -> size check -> series row / probes / snapshot when due -> stop conditions -> (every
``chunk_seconds``) progress frame, ``should_stop``, wall-time limit, checkpoint.
Output times never shorten a step: a row is the first state at or after its nominal time, so
the trajectory does not depend on the output cadence, the chunking or the probes.

A G* probe runs in a helper thread while the loop yields a progress frame every
``chunk_seconds`` (a relaxation or a spectrum can take minutes); its result does not depend on
that. A run with ``limits.wall_s`` stops at the first chunk boundary past that wall time
(counted from the start of this run or its resume) with stop_reason "time_limit" (ok true:
a requested stop, like "cancelled"), after a checkpoint frame from which it can be resumed.
A step that cannot be taken (:class:`~foamlab.engine.errors.IntegrationStopped`: "unstable",
"step_floor") ends the run with ok false and the reason in ``message``; if it left the state
non-finite, no further rows, snapshots or spectra are written from it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from . import checkpoint
from .dynamics import StageDynamics
from .effects import REGISTRY, Constants, build_effects
from .geometry import largest, wrap_positions
from .integrators import IntegrationStopped, make_integrator
from .neighbors import PairList, perpendicular_widths
from .observables import observe, radius_pdf
from .prepare import initial_state
from .probes import gstar_probe
from .removal import remove_vanished
from .schedule import OutputSchedule, ProbeSchedule, gas_stages, snapshot_progress
from .stages import StageClock


@dataclass(frozen=True)
class StepInfo:
    """What a per-step observer (``frames(on_step=...)``) sees after one accepted step.

    ``t`` mechanical time, ``t_star`` coarsening age, ``n`` bubbles now, ``n_before`` bubbles
    before this step's removals, ``stage`` the stage index. :meth:`observe` computes the series
    row of the current state on demand (valid during the call only: the run continues after
    it returns).
    """

    t: float
    t_star: float
    n: int
    n_before: int
    stage: int
    _observe: Callable[[], dict] = field(repr=False, compare=False)

    def observe(self) -> dict:
        """The series row (the same dict as a series frame's ``row``) of the current state."""
        return self._observe()


@dataclass
class Frame:
    """One item of a run's stream: ``kind`` in {"series", "snapshot", "gstar", "progress",
    "stage", "checkpoint", "done"} and its ``data`` (numpy arrays for snapshots)."""

    kind: str
    data: dict = field(default_factory=dict)


def constants_for(scene, r_in: float) -> Constants:
    ph = scene.physics
    return Constants(
        dim=scene.dim, r_in=r_in, f0=ph.sigma0 * r_in, mu0=ph.mu0, epsilon=ph.epsilon,
        k_film=ph.epsilon * r_in**2, r_min=ph.r_min, gas_bulk_ratio=ph.gas_bulk_ratio,
    )


class Simulation:
    """A scene in progress. ``resume`` takes a checkpoint blob produced by :meth:`checkpoint`.

    Owns the state, the shared pair list, the integrator, the running stage's
    :class:`StageClock` (``clock``), the output and probe schedules and the counters of what
    was written; :mod:`foamlab.engine.checkpoint` saves and restores all of it.
    """

    def __init__(self, scene, *, resume: bytes | None = None):
        self.scene = scene
        self.state = initial_state(scene)
        self.set_r_in(float(self.state.rad.mean()))
        if scene.integrator.skin * self.r_in <= 0:
            raise ValueError("skin must be positive")
        self.pairs = PairList(scene.integrator.skin * self.r_in)
        self.integrator = make_integrator(scene.integrator, self.r_in, scene=scene,
                                          pairs=self.pairs)
        self.t_gas0: float | None = None  # when the first gas-exchanging stage began
        self.stage_index = 0
        self.clock: StageClock | None = None  # set when a stage starts
        self.dyn: StageDynamics | None = None
        self.stage_reports: list[dict] = []
        self.outputs = OutputSchedule.of(scene.output)
        self.gas_stage_indices = gas_stages(scene)  # (snapshot_progress, every step)
        self.probes = ProbeSchedule(sorted(scene.probes.gstar.at_t_star)
                                    if scene.probes.gstar else [])
        self._width_key, self._width = None, 0.0  # the box's narrowest width (_size_ok)
        self.rows_emitted = 0
        self.snapshots_emitted = 0
        self.spectra_emitted = 0
        self.row_step = -1  # accepted-step count at the last series row
        self.removed = 0
        self.wall_before = 0.0  # wall time spent before a resume
        self.stop_reason = None
        self.message = ""
        self.ok = True
        self.resumed = resume is not None
        self._bad_state = False  # a stop left the state non-finite: write nothing more of it
        self._chunk_seconds = 0.25
        self._t_wall0 = time.perf_counter()
        self._effect_states: list[dict] | None = None
        if resume is not None:
            self._effect_states = checkpoint.restore(self, resume)

    def set_r_in(self, r_in: float) -> None:
        """``<R_in>`` and the constants derived from it."""
        self.r_in = r_in
        self.consts = constants_for(self.scene, r_in)

    # -- clocks ---------------------------------------------------------------------------
    def t_star(self, t: float | None = None) -> float:
        t = self.state.t if t is None else t
        if self.t_gas0 is None:
            return 0.0
        return float(self.consts.epsilon * (t - self.t_gas0))

    @property
    def n_stages(self) -> int:
        return len(self.scene.stages)

    # -- frames ---------------------------------------------------------------------------
    def _row(self) -> Frame:
        row = observe(self.state, self.pairs, self.consts, self.t_star())
        self.rows_emitted += 1
        self.row_step = self.integrator.stats.accepted
        return Frame("series", {"index": self.rows_emitted - 1, "row": row})

    def _snapshot(self) -> Frame:
        st = self.state
        data = {
            "index": self.snapshots_emitted,
            "t": float(st.t),
            "t_star": self.t_star(),
            "positions": wrap_positions(st.x, st.box, st.tilt),
            "radii": st.rad.copy(),
            "ids": st.ids.copy(),
            "box": st.box.copy(),
            "tilt": float(st.tilt),
        }
        pdf = self.scene.output.radius_pdf
        if pdf is not None:
            data["radius_pdf"] = radius_pdf(st.rad, pdf.bins)
        self.snapshots_emitted += 1
        return Frame("snapshot", data)

    def _gstar(self, target: float) -> Frame:
        d = gstar_probe(self.state, self.scene.probes.gstar, self.consts, self.t_star(), target)
        d["index"] = self.spectra_emitted
        self.spectra_emitted += 1
        return Frame("gstar", d)

    def _due_probes(self) -> Iterator[Frame]:
        """The spectra due now, each computed in a helper thread while progress frames are
        yielded every ``chunk_seconds`` (a probe never goes silent for long)."""
        t_star = self.t_star() if self.t_gas0 is not None else None
        for target in self.probes.due(t_star):
            yield from self._probe(target)

    def _probe(self, target: float) -> Iterator[Frame]:
        box: dict = {}

        def work():
            try:
                box["frame"] = self._gstar(target)
            except BaseException as exc:  # re-raised in the run's thread
                box["error"] = exc

        worker = threading.Thread(target=work, name="foamlab-gstar-probe", daemon=True)
        worker.start()
        while True:
            worker.join(self._chunk_seconds)
            if not worker.is_alive():
                break
            yield self._progress(self._t_wall0, probe=target)
        if "error" in box:
            raise box["error"]
        yield box["frame"]

    def _progress(self, t_wall0: float, probe: float | None = None) -> Frame:
        """A progress frame; ``probe``: the t* target of the G* probe under way, if any."""
        return Frame("progress", {
            "progress": self.overall_progress(), "t": float(self.state.t),
            "t_star": self.t_star(), "N": self.state.n,
            "stage": min(self.stage_index, max(self.n_stages - 1, 0)),  # the last when done
            "steps": self.integrator.stats.accepted,
            "wall_s": self.wall_before + time.perf_counter() - t_wall0,
            **({"probe_t_star": float(probe)} if probe is not None else {}),
        })

    # -- stages ---------------------------------------------------------------------------
    def overall_progress(self) -> float:
        """Mean over stages of each stage's fraction done (1 when the run is over)."""
        if self.n_stages == 0 or self.stage_index >= self.n_stages:
            return 1.0
        p = 0.0
        if self.clock is not None:
            p = self.clock.progress(self.state, self.scene.stages[self.stage_index].until)
        return (self.stage_index + p) / self.n_stages

    def _stage_done(self) -> str | None:
        """Name of the stop condition met, or None."""
        floor = 1e-16 * self.state.n * self.consts.f0 * self.r_in
        return self.clock.stop_reason(self.state, self.scene.stages[self.stage_index].until,
                                      self.integrator.energy, floor)

    def _make_dynamics(self, k: int) -> StageDynamics:
        stage = self.scene.stages[k]
        params = {name: REGISTRY[name].resolve_params(getattr(stage, name, None), self.scene)
                  for name in stage.effects}
        return StageDynamics(build_effects(stage.effects, self.consts, params), self.pairs,
                             self.consts.mu0)

    def _begin_stage(self, k: int, dyn: StageDynamics) -> Iterator[Frame]:
        """Anchor the stage (effects, clock, output schedule); returns frames due at its
        start."""
        st = self.state
        dyn.start(st.t, st)
        self.integrator.reset()
        if dyn.exchanges_gas and self.t_gas0 is None:
            self.t_gas0 = st.t
        self.clock = StageClock.begin(st, dyn, self.scene.stages[k].until, self.t_gas0,
                                      self.consts.epsilon, builds=self.pairs.n_builds,
                                      stats=self.integrator.stats)
        self.outputs.start_stage(dyn.exchanges_gas, st.t, self.t_star())
        yield Frame("stage", {"index": k, "effects": list(self.scene.stages[k].effects),
                              "t": float(st.t)})
        if dyn.exchanges_gas:
            yield from self._due_probes()

    def _resume_stage(self, dyn: StageDynamics) -> None:
        """Give a resumed stage's effects their anchors from the checkpoint."""
        for e, d in zip(dyn.effects, self._effect_states, strict=True):
            e.load_state_dict(d)
        self._effect_states = None

    def _size_ok(self) -> bool:
        st = self.state
        if st.n == 0:
            return True
        key = (st.box.tobytes(), st.tilt)
        if key != self._width_key:  # the box changes only under compress and shear
            self._width_key = key
            self._width = float(perpendicular_widths(st.box, st.tilt).min())
        return 2.0 * largest(st.rad) <= 0.5 * self._width

    # -- the run --------------------------------------------------------------------------
    def frames(self, should_stop: Callable[[], bool] | None = None,
               checkpoint_every: float | None = None,
               chunk_seconds: float = 0.25,
               on_step: Callable[[StepInfo], object] | None = None) -> Iterator[Frame]:
        """Run the scene to its end, yielding frames; see the module docstring.

        ``should_stop()`` is polled between chunks of about ``chunk_seconds`` of work;
        ``on_step(StepInfo)`` is called after every accepted step (after the removal of
        vanished bubbles). Either returning true stops the run with stop_reason "cancelled".
        """
        t_wall0 = self._t_wall0 = time.perf_counter()
        self._chunk_seconds = chunk_seconds
        last_ckpt = time.perf_counter()
        limits = getattr(self.scene, "limits", None)
        wall_limit = limits.wall_s if limits is not None and limits.wall_s is not None \
            else math.inf
        snaps = self.scene.output.snapshots
        if not self.resumed:
            yield self._row()
            if snaps >= 2:
                yield self._snapshot()
        while self.stage_index < self.n_stages:
            k = self.stage_index
            until = self.scene.stages[k].until
            dyn = self.dyn = self._make_dynamics(k)
            self.integrator.use_stage(k)
            if self.clock is None:
                yield from self._begin_stage(k, dyn)
            else:
                self._resume_stage(dyn)
            clock = self.clock
            reason = self._stage_done()
            chunk_t0 = time.perf_counter()
            while reason is None:
                try:
                    self.integrator.step(dyn, self.state, clock.t_end,
                                         r_remove=self.consts.r_min * self.r_in)
                except IntegrationStopped as exc:  # step_floor, unstable
                    self.ok, self.stop_reason, self.message = False, exc.stop_reason, str(exc)
                    self._bad_state = not self.state.is_finite()
                    reason = exc.stop_reason
                    break
                n_before = self.state.n
                if dyn.moves_volumes:
                    nrem = remove_vanished(self.state, self.pairs,
                                           self.consts.r_min * self.r_in,
                                           self.integrator.take_landed())
                    if nrem:
                        self.removed += nrem
                        try:  # quasistatic: re-equilibrated at once
                            self.integrator.settle(dyn, self.state)
                        except IntegrationStopped as exc:
                            self.ok, self.stop_reason = False, exc.stop_reason
                            self.message = str(exc)
                            reason = exc.stop_reason
                            break
                clock.step_taken(until, self.integrator.energy)
                if on_step is not None and on_step(self._step_info(n_before)):
                    reason = self._cancel()
                    break
                if not self._size_ok():
                    self.stop_reason = "bubble_too_large"
                    self.message = ("a bubble's diameter exceeds half the box: the periodic "
                                    "box is too small for the coarsened foam; stopped here")
                    reason = "bubble_too_large"
                    break
                if self.outputs.row_due(self.state.t, self.t_star()):
                    yield self._row()
                    self.outputs.row_written(self.state.t, self.t_star())
                yield from self._due_probes()
                if self.outputs.snapshots_left() and self.outputs.snapshot_due(
                        snapshot_progress(self)):
                    yield self._snapshot()
                    self.outputs.snapshot_written()
                reason = self._stage_done()
                now = time.perf_counter()
                if now - chunk_t0 >= chunk_seconds:
                    chunk_t0 = now
                    yield self._progress(t_wall0)
                    if should_stop is not None and should_stop():
                        reason = self._cancel()
                        break
                    if now - t_wall0 >= wall_limit:
                        yield Frame("checkpoint", {"blob": self.checkpoint(t_wall0)})
                        reason = self._time_limit(wall_limit)
                        break
                    if checkpoint_every is not None and now - last_ckpt >= checkpoint_every:
                        last_ckpt = now
                        yield Frame("checkpoint", {"blob": self.checkpoint(t_wall0)})
            self.stage_reports.append(clock.report(
                k, self.scene.stages[k].effects, reason, self.state, self.integrator.stats,
                dyn.n_evaluations, self.pairs.n_builds))
            if self.row_step != self.integrator.stats.accepted and not self._bad_state:
                yield self._row()  # the stage's last state, unless just written
            if self.stop_reason is not None:  # the run ends, not only the stage
                break
            self.stage_index += 1
            self.clock = None
        if self.stop_reason is None:
            self.stop_reason = "completed"
        # probes at t* = 0 in a scene without gas exchange measure the final state
        if self.stop_reason == "completed" and self.t_gas0 is None:
            for target in self.probes.at_zero():
                yield from self._probe(target)
        if snaps >= 1 and not self._bad_state:
            yield self._snapshot()
        yield self._progress(t_wall0)
        yield Frame("done", self.summary(time.perf_counter() - t_wall0 + self.wall_before))

    def _cancel(self) -> str:
        self.stop_reason, self.message = "cancelled", "cancelled by request"
        return "cancelled"

    def _time_limit(self, wall_limit: float) -> str:
        self.stop_reason = "time_limit"
        self.message = (f"stopped at the wall-time limit limits.wall_s = {wall_limit:g} s; the "
                        "checkpoint written before this summary continues the run")
        return "time_limit"

    def _step_info(self, n_before: int) -> StepInfo:
        def row() -> dict:
            return observe(self.state, self.pairs, self.consts, self.t_star())

        return StepInfo(t=float(self.state.t), t_star=self.t_star(), n=self.state.n,
                        n_before=n_before, stage=self.stage_index, _observe=row)

    def summary(self, wall_s: float) -> dict:
        stats = self.integrator.stats.as_dict()
        return {
            "ok": self.ok,
            "stop_reason": self.stop_reason,
            "message": self.message,
            "wall_s": wall_s,
            "t_end": float(self.state.t),
            "t_star_end": self.t_star(),
            "n_initial": int(self.scene.n),
            "n_final": self.state.n,
            "removed": self.removed,
            "r_in": self.r_in,
            "integrator": {"method": self.integrator.method, **stats,
                           **self.integrator.summary_extra()},
            "stages": self.stage_reports,
            "probes": {"requested": self.probes.targets,
                       "taken": self.probes.targets[: self.probes.taken]},
            "rows": self.rows_emitted,
            "snapshots": self.snapshots_emitted,
            "pair_builds": self.pairs.n_builds,
            "resumed": self.resumed,
        }

    def checkpoint(self, t_wall0: float) -> bytes:
        """Everything needed to continue bit-identically, as npz bytes
        (:mod:`foamlab.engine.checkpoint`)."""
        return checkpoint.save(self, self.wall_before + time.perf_counter() - t_wall0)
