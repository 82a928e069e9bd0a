"""The scene: the validated description of one run (:mod:`.schema`) and named scenes
(:mod:`.presets`)."""

from __future__ import annotations

from . import presets
from .schema import Scene, SceneError, format_loc, load_scene, max_n_limit, scene_schema

__all__ = ["Scene", "SceneError", "format_loc", "load_scene", "max_n_limit", "presets",
           "scene_schema"]
