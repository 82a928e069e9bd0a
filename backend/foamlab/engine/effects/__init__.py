"""Registry of effects by name: one file per effect, one entry here.

A stage lists effect names; :func:`build_effects` instantiates exactly those, and nothing
else is evaluated (docs/model.md §5: "an effect not listed costs nothing").
"""

from __future__ import annotations

from .base import Constants, Effect, Evaluation
from .compress import Compress
from .elastic import Elastic
from .gas_bulk import GasBulk
from .gas_film import GasFilm
from .shear import Shear

REGISTRY: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    """Add an effect class under its ``name``."""
    if not cls.name or cls.name in REGISTRY:
        raise ValueError(f"effect name {cls.name!r} missing or taken")
    REGISTRY[cls.name] = cls
    return cls


for _cls in (Elastic, GasFilm, GasBulk, Compress, Shear):
    register(_cls)


def build_effects(names, consts: Constants, params: dict | None = None) -> list[Effect]:
    """Instantiate the named effects, in order, with their per-effect params."""
    params = params or {}
    out = []
    for name in names:
        if name not in REGISTRY:
            raise KeyError(f"unknown effect {name!r}; known: {sorted(REGISTRY)}")
        out.append(REGISTRY[name](consts, params.get(name)))
    return out


__all__ = ["REGISTRY", "Constants", "Effect", "Evaluation", "build_effects", "register"]
