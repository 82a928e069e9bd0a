"""Running a scene: stages, stop conditions, outputs, probes, checkpoints.

:class:`Simulation` owns the state, the shared pair list and the integrator; each stage gets a
:class:`StageDynamics` built from its listed effects only. ``Simulation.frames()`` is a
generator of :class:`Frame` objects (series rows, snapshots, G* spectra, progress,
checkpoints, done); it checks ``should_stop`` between chunks of steps, so a caller can cancel.

Loop order per accepted step (documented like HOOMD's ``Simulation.run``):
integrator step -> removal of vanished bubbles (gas stages) -> ``on_step`` hook -> size check
-> series row / probes / snapshot when due -> stop conditions.
Output times never shorten a step: a row is the first state at or after its nominal time, so
the trajectory does not depend on the output cadence, the chunking or the probes.
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .dynamics import StageDynamics
from .effects import Constants, build_effects
from .geometry import wrap_positions
from .integrators import StepSizeFloor, make_integrator
from .neighbors import PairList, perpendicular_widths
from .observables import observe, radius_pdf
from .prepare import initial_state
from .removal import remove_vanished

CHECKPOINT_VERSION = 1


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
    """A scene in progress. ``resume`` takes a checkpoint blob produced by this class."""

    def __init__(self, scene, *, resume: bytes | None = None):
        self.scene = scene
        self.state = initial_state(scene)
        self.r_in = float(self.state.rad.mean())
        self.consts = constants_for(scene, self.r_in)
        self.pairs = PairList(scene.integrator.skin * self.r_in)
        self.integrator = make_integrator(scene.integrator.model_dump(), self.r_in)
        self.t_gas0: float | None = None
        self.stage_index = 0
        self.stage_ctx: dict | None = None  # per-stage counters, set when a stage starts
        self.stage_reports: list[dict] = []
        self.rows_emitted = 0
        self.snapshots_emitted = 0
        self.spectra_emitted = 0
        self.next_row_t = math.inf
        self.next_row_ts = math.inf
        self.probe_targets = sorted(scene.probes.gstar.at_t_star) if scene.probes.gstar else []
        self.probe_index = 0
        self.removed = 0
        self.wall_before = 0.0  # wall time spent before a resume
        self.stop_reason = None
        self.message = ""
        self.ok = True
        self.resumed = resume is not None
        self.snap_next = 1
        self.row_step = -1  # accepted-step count at the last series row
        self.dyn: StageDynamics | None = None
        self._effect_states: list[dict] | None = None
        if resume is not None:
            self._load_checkpoint(resume)
        if scene.integrator.skin * self.r_in <= 0:
            raise ValueError("skin must be positive")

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
        from .rheology import gstar_spectrum

        probe = self.scene.probes.gstar
        st = self.state
        relax_info = None
        if probe.relax:
            st, relax_info = self._relaxed_copy(probe.relax_ftol)
        omega = np.logspace(math.log10(probe.omega.min), math.log10(probe.omega.max),
                            probe.omega.points)
        spec = gstar_spectrum(st.x, st.rad, st.box, f0=self.consts.f0, omega=omega,
                              damping=probe.damping, tilt=st.tilt, mu0=self.consts.mu0)
        eps = self.consts.epsilon if self.consts.epsilon > 0 else None
        d = spec.to_dict(t=float(self.state.t), t_star=self.t_star(), epsilon=eps)
        d["t_star_target"] = float(target)
        d["relaxed"] = relax_info
        d["index"] = self.spectra_emitted
        self.spectra_emitted += 1
        return Frame("gstar", d)

    def _relaxed_copy(self, ftol: float):
        """A copy of the state relaxed to force balance at frozen radii (FIRE on the elastic
        energy, largest net force below ``ftol * F0``): linear response is taken about a
        minimum. The run's own state is untouched."""
        from .minimize import fire_relax

        st = self.state.copy()
        steps, fmax, energy = fire_relax(st.x, st.rad, st.box, self.consts.f0, ftol=ftol,
                                         tilt=st.tilt)
        return st, {"steps": steps, "max_force_over_f0": float(fmax), "energy": float(energy)}

    def _progress(self, t_wall0: float) -> Frame:
        return Frame("progress", {
            "progress": self.overall_progress(), "t": float(self.state.t),
            "t_star": self.t_star(), "N": self.state.n,
            "stage": min(self.stage_index, max(self.n_stages - 1, 0)),  # the last when done
            "steps": self.integrator.stats.accepted,
            "wall_s": self.wall_before + time.perf_counter() - t_wall0,
        })

    # -- progress & stop conditions -------------------------------------------------------
    def stage_progress(self) -> float:
        ctx = self.stage_ctx
        if ctx is None:
            return 0.0
        until = self.scene.stages[self.stage_index].until
        st = self.state
        p = 0.0
        if ctx["t_end"] < math.inf and ctx["t_end"] > ctx["t0"]:
            p = max(p, (st.t - ctx["t0"]) / (ctx["t_end"] - ctx["t0"]))
        if until is not None:
            if until.n_below is not None and ctx["n0"] > until.n_below:
                p = max(p, (ctx["n0"] - st.n) / (ctx["n0"] - until.n_below))
            if until.steps is not None:
                p = max(p, ctx["steps"] / until.steps)
            if until.relaxed is not None:
                p = max(p, ctx["relax_count"] / until.relaxed.window)
        return min(max(p, 0.0), 1.0)

    def overall_progress(self) -> float:
        if self.n_stages == 0:
            return 1.0
        if self.stage_index >= self.n_stages:
            return 1.0
        return (self.stage_index + self.stage_progress()) / self.n_stages

    def _stage_done(self) -> str | None:
        """Name of the stop condition met, or None."""
        ctx = self.stage_ctx
        st = self.state
        until = self.scene.stages[self.stage_index].until
        if st.t >= ctx["t_end"]:
            return ctx["t_end_reason"]
        if until is None:
            return None
        if until.n_below is not None and st.n < until.n_below:
            return "n_below"
        if until.steps is not None and ctx["steps"] >= until.steps:
            return "steps"
        # the integrator's energy is that of the current state only once the stage has taken
        # a step (before, it is 0 or left from another stage: a first-stage relax would end
        # at once)
        if until.relaxed is not None and ctx["steps"] > 0:
            e = self.integrator.energy
            if e < 1e-16 * st.n * self.consts.f0 * self.r_in:
                return "relaxed"
            if ctx["relax_count"] >= until.relaxed.window:
                return "relaxed"
        return None

    def _update_relaxation(self) -> None:
        ctx = self.stage_ctx
        until = self.scene.stages[self.stage_index].until
        if until is None or until.relaxed is None:
            return
        e = self.integrator.energy
        prev = ctx["e_prev"]
        if prev is not None and abs(e - prev) <= until.relaxed.rtol * max(abs(prev), 1e-300):
            ctx["relax_count"] += 1
        else:
            ctx["relax_count"] = 0
        ctx["e_prev"] = e

    # -- stages ---------------------------------------------------------------------------
    def _make_dynamics(self, k: int) -> StageDynamics:
        stage = self.scene.stages[k]
        params = {}
        for name in stage.effects:
            block = getattr(stage, name, None)
            if name == "compress":
                block = block.model_copy(update={
                    "phi_target": block.phi_target if block.phi_target is not None
                    else self.scene.phi})
            params[name] = block
        return StageDynamics(build_effects(stage.effects, self.consts, params), self.pairs)

    def _begin_stage(self, k: int, dyn: StageDynamics) -> list[Frame]:
        """Anchor the stage (schedules, clocks); returns frames due at its start."""
        frames = []
        st = self.state
        dyn.start(st.t, st)
        self.integrator.reset()
        if dyn.exchanges_gas and self.t_gas0 is None:
            self.t_gas0 = st.t
        until = self.scene.stages[k].until
        t_end, reason = math.inf, None
        if dyn.end_time() is not None:
            t_end, reason = dyn.end_time(), "compressed"
        if until is not None and until.t is not None and st.t + until.t < t_end:
            t_end, reason = st.t + until.t, "t"
        if until is not None and until.t_star is not None and dyn.exchanges_gas:
            te = self.t_gas0 + until.t_star / self.consts.epsilon
            if te < t_end:
                t_end, reason = max(te, st.t), "t_star"
        self.stage_ctx = {"t0": float(st.t), "n0": st.n, "t_end": t_end, "t_end_reason": reason,
                          "steps": 0, "relax_count": 0, "e_prev": None,
                          "builds0": self.pairs.n_builds,
                          "acc0": self.integrator.stats.accepted,
                          "rej0": self.integrator.stats.rejected}
        out = self.scene.output
        self.next_row_t = math.inf
        self.next_row_ts = math.inf
        if dyn.exchanges_gas and out.series_dt_star:
            self.next_row_ts = (math.floor(self.t_star() / out.series_dt_star) + 1) * \
                out.series_dt_star
        elif not dyn.exchanges_gas and out.series_dt:
            self.next_row_t = (math.floor(st.t / out.series_dt) + 1) * out.series_dt
        frames.append(Frame("stage", {"index": k, "effects": list(self.scene.stages[k].effects),
                                      "t": float(st.t)}))
        if dyn.exchanges_gas:
            frames.extend(self._due_probes())
        return frames

    def _due_probes(self) -> list[Frame]:
        frames = []
        while (self.probe_index < len(self.probe_targets) and self.t_gas0 is not None
               and self.t_star() >= self.probe_targets[self.probe_index]):
            frames.append(self._gstar(self.probe_targets[self.probe_index]))
            self.probe_index += 1
        return frames

    def _end_stage(self, k: int, dyn: StageDynamics, reason: str) -> None:
        ctx = self.stage_ctx
        stats = self.integrator.stats
        self.stage_reports.append({
            "index": k, "effects": list(self.scene.stages[k].effects), "stop": reason,
            "t_start": float(ctx["t0"]), "t_end": float(self.state.t),
            "steps_accepted": stats.accepted - ctx["acc0"],
            "steps_rejected": stats.rejected - ctx["rej0"],
            "evaluations": dyn.n_evaluations, "pair_builds": self.pairs.n_builds - ctx["builds0"],
            "n_start": ctx["n0"], "n_end": self.state.n,
        })

    def _size_ok(self) -> bool:
        st = self.state
        if st.n == 0:
            return True
        width = float(perpendicular_widths(st.box, st.tilt).min())
        return 2.0 * float(st.rad.max()) <= 0.5 * width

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
        t_wall0 = time.perf_counter()
        last_ckpt = time.perf_counter()
        snaps = self.scene.output.snapshots
        if not self.resumed:
            yield self._row()
            if snaps >= 2:
                yield self._snapshot()
        while self.stage_index < self.n_stages:
            k = self.stage_index
            dyn = self.dyn = self._make_dynamics(k)
            if self.stage_ctx is None:
                yield from self._begin_stage(k, dyn)
            else:
                for e, d in zip(dyn.effects, self._effect_states, strict=True):
                    e.load_state_dict(d)
                self._effect_states = None
            reason = self._stage_done()
            chunk_t0 = time.perf_counter()
            while reason is None:
                try:
                    self.integrator.step(dyn, self.state, self.stage_ctx["t_end"])
                except StepSizeFloor as exc:  # also UnstableStep (stop_reason "unstable")
                    self.ok, self.stop_reason, self.message = False, exc.stop_reason, str(exc)
                    reason = exc.stop_reason
                    break
                self.stage_ctx["steps"] += 1
                n_before = self.state.n
                if dyn.moves_volumes:
                    nrem = remove_vanished(self.state, self.pairs,
                                           self.consts.r_min * self.r_in)
                    if nrem:
                        self.removed += nrem
                        self.integrator.reset()
                self._update_relaxation()
                if on_step is not None and on_step(self._step_info(n_before)):
                    reason = self._cancel()
                    break
                if not self._size_ok():
                    self.stop_reason = "bubble_too_large"
                    self.message = ("a bubble's diameter exceeds half the box: the periodic "
                                    "box is too small for the coarsened foam; stopped here")
                    reason = "bubble_too_large"
                    break
                if self.t_star() >= self.next_row_ts or self.state.t >= self.next_row_t:
                    yield self._row()
                    out = self.scene.output
                    if self.next_row_ts < math.inf:
                        self.next_row_ts = (math.floor(self.t_star() / out.series_dt_star)
                                            + 1) * out.series_dt_star
                    if self.next_row_t < math.inf:
                        self.next_row_t = (math.floor(self.state.t / out.series_dt) + 1) * \
                            out.series_dt
                yield from self._due_probes()
                if snaps >= 3 and self.snap_next < snaps - 1 and \
                        self.overall_progress() >= self.snap_next / (snaps - 1):
                    yield self._snapshot()
                    self.snap_next += 1
                reason = self._stage_done()
                now = time.perf_counter()
                if now - chunk_t0 >= chunk_seconds:
                    chunk_t0 = now
                    yield self._progress(t_wall0)
                    if should_stop is not None and should_stop():
                        reason = self._cancel()
                        break
                    if checkpoint_every is not None and now - last_ckpt >= checkpoint_every:
                        last_ckpt = now
                        yield Frame("checkpoint", {"blob": self.checkpoint(t_wall0)})
            self._end_stage(k, dyn, reason)
            if self.row_step != self.integrator.stats.accepted:
                yield self._row()  # the stage's last state, unless just written
            if reason in ("step_floor", "unstable", "bubble_too_large", "cancelled"):
                break
            self.stage_index += 1
            self.stage_ctx = None
        if self.stop_reason is None:
            self.stop_reason = "completed"
        # probes at t* = 0 in a scene without gas exchange measure the final state
        if self.stop_reason == "completed":
            while self.probe_index < len(self.probe_targets) and \
                    self.probe_targets[self.probe_index] == 0.0 and self.t_gas0 is None:
                yield self._gstar(0.0)
                self.probe_index += 1
        if snaps >= 1:
            yield self._snapshot()
        yield self._progress(t_wall0)
        yield Frame("done", self.summary(time.perf_counter() - t_wall0 + self.wall_before))

    def _cancel(self) -> str:
        self.stop_reason, self.message = "cancelled", "cancelled by request"
        return "cancelled"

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
            "integrator": {"method": self.integrator.method, **stats},
            "stages": self.stage_reports,
            "probes": {"requested": self.probe_targets,
                       "taken": self.probe_targets[: self.probe_index]},
            "rows": self.rows_emitted,
            "snapshots": self.snapshots_emitted,
            "pair_builds": self.pairs.n_builds,
            "resumed": self.resumed,
        }

    # -- checkpoints ----------------------------------------------------------------------
    def checkpoint(self, t_wall0: float) -> bytes:
        """Everything needed to continue bit-identically, as npz bytes."""
        st = self.state
        arrays = {"x": st.x, "vol": st.vol, "rad": st.rad, "box": st.box, "ids": st.ids}
        arrays.update(self.pairs.state_dict())
        arrays.update(self.integrator.state_dict())
        effect_states = []
        if self.stage_ctx is not None:
            effect_states = [e.state_dict() for e in self.dyn.effects]
        meta = {
            "version": CHECKPOINT_VERSION, "tilt": st.tilt, "t": st.t, "t_gas0": self.t_gas0,
            "stage_index": self.stage_index, "stage_ctx": self.stage_ctx,
            "stage_reports": self.stage_reports, "rows": self.rows_emitted,
            "snapshots": self.snapshots_emitted, "spectra": self.spectra_emitted,
            "next_row_t": self.next_row_t, "next_row_ts": self.next_row_ts,
            "probe_index": self.probe_index, "removed": self.removed,
            "snap_next": self.snap_next, "r_in": self.r_in, "row_step": self.row_step,
            "wall": self.wall_before + time.perf_counter() - t_wall0,
            "n_effects": len(effect_states),
        }
        for k, d in enumerate(effect_states):
            for key, val in d.items():
                arrays[f"effect{k}__{key}"] = np.asarray(val)
        buf = io.BytesIO()
        np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return buf.getvalue()

    def _load_checkpoint(self, blob: bytes) -> None:
        with np.load(io.BytesIO(blob)) as z:
            d = {k: z[k] for k in z.files}
        meta = json.loads(bytes(d.pop("meta")).decode())
        if meta.get("version") != CHECKPOINT_VERSION:
            raise ValueError("checkpoint: unsupported version")
        st = self.state
        st.x, st.vol, st.rad, st.box = d["x"], d["vol"], d["rad"], d["box"]
        st.ids, st.tilt, st.t = d["ids"], float(meta["tilt"]), float(meta["t"])
        self.r_in = float(meta["r_in"])
        self.consts = constants_for(self.scene, self.r_in)
        self.pairs.load_state_dict(d)
        self.integrator.load_state_dict(d, st)
        self.t_gas0 = meta["t_gas0"]
        self.stage_index = meta["stage_index"]
        self.stage_ctx = meta["stage_ctx"]
        self.stage_reports = meta["stage_reports"]
        self.rows_emitted, self.snapshots_emitted = meta["rows"], meta["snapshots"]
        self.spectra_emitted = meta["spectra"]
        self.next_row_t = _inf(meta["next_row_t"])
        self.next_row_ts = _inf(meta["next_row_ts"])
        self.probe_index, self.removed = meta["probe_index"], meta["removed"]
        self.snap_next, self.wall_before = meta["snap_next"], meta["wall"]
        self.row_step = meta["row_step"]
        states = []
        for k in range(meta["n_effects"]):
            prefix = f"effect{k}__"
            states.append({key[len(prefix):]: v for key, v in d.items() if key.startswith(prefix)})
        self._effect_states = states


def _inf(v):
    return math.inf if v is None or (isinstance(v, float) and math.isinf(v)) else float(v)
