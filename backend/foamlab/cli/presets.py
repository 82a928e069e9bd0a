"""``foamlab presets [NAME]``: list the named scenes, or print one."""

from __future__ import annotations

import json

from .common import _fail


def cmd_presets(args) -> int:
    from ..scene.presets import PRESETS

    if args.name:
        if args.name not in PRESETS:
            return _fail(f"unknown preset {args.name!r}; known: {', '.join(PRESETS)}")
        print(json.dumps(PRESETS[args.name], indent=2))
    else:
        for name, sc in PRESETS.items():
            print(f"{name:18s} {sc['name']}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("presets", help="list the named scenes, or print one")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_presets)
