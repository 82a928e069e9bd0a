from __future__ import annotations

from fastapi import APIRouter, HTTPException

from foamlab.scene import scene_schema
from foamlab.scene.presets import PRESETS, get_preset

router = APIRouter(tags=["scenes"])


@router.get("/presets")
def list_presets() -> dict:
    """The named scenes (the paper's and small ones): name -> scene."""
    return {"presets": {name: get_preset(name) for name in PRESETS}}


@router.get("/presets/{name}")
def one_preset(name: str) -> dict:
    if name not in PRESETS:
        raise HTTPException(404, f"no preset {name[:60]!r}; known: {', '.join(PRESETS)}")
    return get_preset(name)


@router.get("/schema/scene")
def schema() -> dict:
    """The scene JSON Schema (docs/model.md describes every field)."""
    return scene_schema()
