"""``foamlab schema``: print the scene JSON Schema."""

from __future__ import annotations

import json


def cmd_schema(args) -> int:
    from ..scene import scene_schema

    print(json.dumps(scene_schema(), indent=2))
    return 0


def register(sub) -> None:
    s = sub.add_parser("schema", help="print the scene JSON Schema")
    s.set_defaults(func=cmd_schema)
