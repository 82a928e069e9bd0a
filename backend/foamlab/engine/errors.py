"""Why a run cannot go on: the exceptions the run loop turns into a stop reason.

Every way a step cannot be taken raises a subclass of :class:`IntegrationStopped`, whose
``stop_reason`` the run reports (summary ``stop_reason``, ``ok`` false, ``message`` the text).
They live here, below every other engine module, so that kernels' callers (the pair list, the
integrators) can raise them without import cycles.
"""

from __future__ import annotations


class IntegrationStopped(RuntimeError):
    """No further step can be taken; ``stop_reason`` names why (the run's stop reason)."""

    stop_reason = "integration_stopped"


class StepSizeFloor(IntegrationStopped):
    """The adaptive step fell below its floor: the run cannot proceed at this tolerance."""

    stop_reason = "step_floor"


class UnstableStep(IntegrationStopped):
    """A step would make the state meaningless: a gas volume negative (a bubble vanishing
    within one step) or a position, radius or box non-finite (a step far beyond the stability
    limit)."""

    stop_reason = "unstable"


class StateOutOfRange(UnstableStep):
    """A state the kernels cannot represent reached the pair list (nothing was indexed): an
    adaptive integrator rejects such a trial step and shrinks it; elsewhere the run stops."""


class NonFiniteState(StateOutOfRange):
    """Non-finite positions, radii or box reached a kernel that indexes by them (the pair
    list's cell list)."""


class DriftedState(StateOutOfRange):
    """Positions moved more than 100 boxes between two pair-list builds (image vectors are
    int8)."""
