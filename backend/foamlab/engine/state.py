"""The dynamical state of a foam: positions, gas volumes, box."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import radius_of


@dataclass
class State:
    """N bubbles in a periodic (possibly sheared) box.

    ``x`` [n, dim] positions (not necessarily wrapped), ``vol`` [n] gas volumes (the integrated
    variable, docs/model.md §3), ``rad`` [n] radii kept consistent with ``vol``, ``box`` [dim] side
    lengths, ``tilt`` Lees–Edwards strain, ``t`` mechanical time, ``ids`` [n] the bubbles'
    original indices (removal keeps the order of the rest).
    """

    x: np.ndarray
    vol: np.ndarray
    rad: np.ndarray
    box: np.ndarray
    tilt: float = 0.0
    t: float = 0.0
    ids: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        if self.ids is None:
            self.ids = np.arange(self.x.shape[0], dtype=np.int64)

    @property
    def n(self) -> int:
        return self.x.shape[0]  # (a Python int: a shape's entries are)

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    def is_finite(self) -> bool:
        """Are positions, volumes, radii, box, tilt and time all finite?"""
        return bool(np.isfinite(self.x).all() and np.isfinite(self.vol).all()
                    and np.isfinite(self.rad).all() and np.isfinite(self.box).all()
                    and np.isfinite(self.tilt) and np.isfinite(self.t))

    def sync_radii(self) -> None:
        self.rad = radius_of(self.vol, self.dim)

    def copy(self) -> State:
        return State(self.x.copy(), self.vol.copy(), self.rad.copy(), self.box.copy(),
                     float(self.tilt), float(self.t), self.ids.copy())
