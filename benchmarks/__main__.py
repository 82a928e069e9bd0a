"""Run every benchmark and print one table: ``python -m benchmarks [--quick]``.

Each ``bench_*.py`` module here exposes ``main(argv) -> list[dict]`` and prints its own rows
as it goes; this runner adds the machine and date and prints a summary table at the end.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import platform
import sys

MODULES = ["bench_engine", "bench_gstar", "bench_service"]


def machine() -> str:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--only", choices=MODULES, action="append")
    args = ap.parse_args(argv)
    here = os.path.dirname(__file__)
    sys.path.insert(0, here)
    print(f"# {dt.datetime.now().isoformat(timespec='minutes')} on {machine()}")
    table = []
    for name in args.only or MODULES:
        if not os.path.exists(os.path.join(here, f"{name}.py")):
            continue
        mod = importlib.import_module(name)
        rows = mod.main(["--quick"] if args.quick else [])
        table.extend((name, r) for r in rows or [])
    print("\n| module | benchmark | figures |\n|---|---|---|")
    for name, r in table:
        label = r.get("bench", "")
        figs = ", ".join(f"{k}={fmt(v)}" for k, v in r.items() if k != "bench")
        print(f"| {name} | {label} | {figs} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
