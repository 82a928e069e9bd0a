"""``foamlab presets [NAME]``: list the named scenes, or print one."""

from __future__ import annotations

import json

from .common import _fail


def cmd_presets(args) -> int:
    from ..scene.presets import PRESETS, describe

    if args.name:
        if args.name not in PRESETS:
            return _fail(f"unknown preset {args.name!r}; known: {', '.join(PRESETS)}")
        print(json.dumps(PRESETS[args.name], indent=2))
    else:
        print(f"{'name':16s} {'dim':>3s} {'n':>6s} {'phi':>5s}  {'expected run time':20s} title")
        for name in PRESETS:
            d = describe(name)
            print(f"{name:16s} {d['dim']:3d} {d['n']:6d} {d['phi']:5.2f}  "
                  f"{d['expected_run_time']:20s} {d['title']}")
        print("(run times: `foamlab run --preset NAME` on a 2-core 2.6 GHz machine, about 2x "
              "that at 2.0 GHz; the first run of a fresh install also compiles the kernels, "
              "about 20 s more; docs/benchmarks.md)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("presets", help="list the named scenes (dim, n, phi, expected run "
                                       "time), or print one")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_presets)
