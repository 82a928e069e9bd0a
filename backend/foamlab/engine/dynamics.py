"""A stage's equations of motion, composed from the effects it lists and nothing else.

Forces and methods are apart, as in HOOMD (``forces=[...]`` and an integration method):
effects add forces ``F`` [n, dim], background velocities ``v_bg`` [n, dim] (shear,
compression) and gas-volume rates ``dV/dt`` [n]; :class:`StageDynamics` owns the
overdamped mobility, ``dx/dt = F / mu0 + v_bg`` (Durian, PRL 75, 4780 (1995),
doi:10.1103/PhysRevLett.75.4780), handing ``mu0`` to the force effects, which fold it into
their force constant (one pass over the pairs; see
:func:`foamlab.engine.effects.elastic.scaled_elastic_forces` for the measured reason), and
keeps the pair list and the memory order of the bubbles (:meth:`StageDynamics.upkeep`), so an
integrator only integrates ``dy/dt = f(t, y)``.

Components no effect moves are never touched (a gas-only stage leaves positions bit-for-bit
unchanged and never calls the force kernel; an elastic-only stage never computes a contact
area). The Python loop over effects costs a few microseconds per evaluation (measured in
benchmarks/), small next to the pair kernels at the sizes that matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .effects import Effect, Evaluation
from .neighbors import PairList
from .parallel import zero


@dataclass(frozen=True)
class Reindex:
    """What :meth:`StageDynamics.upkeep` did that invalidates rates an integrator stores.

    ``stale_history``: a bubble was moved to another periodic image while an affine flow runs
    (the background velocity depends on position, so rates of earlier states no longer match);
    ``perm``: the bubbles were permuted (new index k holds old bubble ``perm[k]``), or None.
    """

    stale_history: bool
    perm: np.ndarray | None


class StageDynamics:
    """The equations of motion of one stage.

    Parameters: ``effects`` (instantiated, in the order listed), ``pairs`` (the shared
    :class:`PairList`), ``mu0`` (the drag coefficient: mobility ``1/mu0``).
    """

    def __init__(self, effects: list[Effect], pairs: PairList, mu0: float):
        self.effects = effects
        self.pairs = pairs
        self.mu0 = float(mu0)
        self.force_effects = [e for e in effects if e.adds_forces]
        self.flow_effects = [e for e in effects if e.adds_flow]
        self.volume_effects = [e for e in effects if e.moves_volumes]
        self.deformers = [e for e in effects if e.deforms_box]
        self.moves_positions = bool(self.force_effects or self.flow_effects)
        self.moves_volumes = bool(self.volume_effects)
        self.needs_pairs = any(e.needs_pairs for e in effects)
        self.exchanges_gas = any(e.exchanges_gas for e in effects)
        # one effect reads the pair list: it may compute the pair geometry on the fly
        # (:func:`foamlab.engine.effects.elastic.fused_elastic_forces`)
        self.sole_pair_user = sum(bool(e.needs_pairs) for e in effects) == 1
        # the pair effects are exactly elastic (the only force) and gas_film (the only volume
        # effect): the elastic pass may add the film fluxes in the same pass over the pairs
        # (:func:`foamlab.engine.effects.elastic.fused_elastic_film`)
        pair_names = sorted(e.name for e in effects if e.needs_pairs)
        self.film_with_elastic = None
        if pair_names == ["elastic", "gas_film"] and \
                [e.name for e in self.force_effects] == ["elastic"] and \
                [e.name for e in self.volume_effects] == ["gas_film"]:
            self.film_with_elastic = self.volume_effects[0]
        self.n_evaluations = 0
        self.last = None  # the last Evaluation (energy of the last state seen)

    def start(self, t0: float, state) -> None:
        for e in self.effects:
            e.start(t0, state.box, state.tilt, state)

    def stage_end(self) -> tuple[float, str] | None:
        """``(time, stop reason)`` at which a listed effect ends the stage itself (the earliest),
        or None."""
        best = None
        for e in self.effects:
            if e.ends_stage is not None:
                t = e.end_time()
                if best is None or t < best[0]:
                    best = (t, e.ends_stage)
        return best

    def box_at(self, t: float, box: np.ndarray, tilt: float) -> tuple[np.ndarray, float]:
        for e in self.deformers:
            box, tilt = e.box_at(t, box, tilt)
        return box, tilt

    def upkeep(self, state, shift=None) -> Reindex | None:
        """Housekeeping at an accepted state, before its rates are evaluated: the box follows
        its schedule, the pair list is made valid (a rebuild wraps positions into the primary
        cell) and, every few builds for large N, the bubbles are reordered by cell
        (:meth:`PairList.wants_sort`: keeps the pair loop's memory access local). Returns what
        an integrator must do to the rates it stores (:class:`Reindex`), or None. ``shift``:
        the state's shift from the list's build, computed by the integrator's last pass
        (:meth:`PairList.is_valid`), or None."""
        self.last = None  # its pair arrays and geometry are freed before a rebuild's
        if self.deformers:
            box, tilt = self.box_at(state.t, state.box, state.tilt)
            state.box, state.tilt = np.array(box, dtype=np.float64), float(tilt)
        if not self.needs_pairs:
            return None
        pl = self.pairs
        if not pl.ensure(state.x, state.rad, state.box, state.tilt, wrap=True, shift=shift):
            return None
        stale = bool(self.deformers) and pl.wrapped_any
        perm = None
        if pl.wants_sort(state.n):
            perm = pl.cell_order
            state.x = np.ascontiguousarray(state.x[perm])
            state.vol = state.vol[perm]
            state.rad = state.rad[perm]
            state.ids = state.ids[perm]
            # the list a build of the re-sorted state would give, from the one just built
            # (no second scan), or else that build
            if not pl.reorder(perm, state.x, state.rad):
                pl.build(state.x, state.rad, state.box, state.tilt, wrap=True)
        if not stale and perm is None:
            return None
        return Reindex(stale, perm)

    def evaluate(self, t, x, rad, box, tilt, dx, dv, check_pairs: bool = True,
                 shift=None) -> Evaluation:
        """Fill dx [n, dim] and dv [n] (zeroed here if moved) at state (t, x, rad).

        ``dx = F / mu0 + v_bg``: the force effects' forces over the drag, then the background
        velocities.
        ``check_pairs=False`` when the caller has just made the pair list valid for x;
        ``shift``: x's shift from the list's build, if the caller computed it
        (:meth:`PairList.is_valid`)."""
        self.last = None  # (see upkeep)
        box, tilt = self.box_at(t, box, tilt)
        pl = self.pairs
        if self.needs_pairs and check_pairs:
            pl.ensure(x, rad, box, tilt, shift=shift)
        ev = Evaluation(t, x, rad, box, tilt, pl.pi, pl.pj, pl.m, pl)
        ev.sole_pair_user = self.sole_pair_user
        film = self.film_with_elastic
        if film is not None:
            zero(dv)  # before the forces: the elastic pass may add the film fluxes
            ev.film_k, ev.film_dv = film.consts.k_film, dv
        if self.moves_positions:
            zero(dx)
            for e in self.force_effects:
                e.add_forces(ev, dx, self.mu0)
            for e in self.flow_effects:
                e.add_flow(ev, dx)
        ev.film_dv = None
        if self.moves_volumes:
            if film is None:
                zero(dv)
            for e in self.volume_effects:
                e.add_volume_rates(ev, dv)
        self.n_evaluations += 1
        self.last = ev
        return ev
