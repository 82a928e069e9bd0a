"""foamlab: a simulation lab for wet foams (Durian's bubble model with coarsening)."""

from importlib import metadata as _md

try:
    __version__ = _md.version("foamlab")
except _md.PackageNotFoundError:  # pragma: no cover - running from a bare source tree
    __version__ = "0.0.0"

from .runner import Result, run, stream  # noqa: E402
from .scene import (  # noqa: E402
    Scene,
    SceneError,
    load_scene,
    presets,  # noqa: E402
)

__all__ = ["presets", "Result", "Scene", "SceneError", "__version__", "load_scene", "run", "stream"]
