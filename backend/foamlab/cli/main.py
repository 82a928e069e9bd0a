"""The ``foamlab`` parser: one module per command registers its subcommand.

Exit codes are those of :mod:`.common`. ``serve`` is registered by the service
(:mod:`foamlab.service.serve`, imported when the parser is built), the only command that
imports the service.
"""

from __future__ import annotations

import argparse
import functools
import sys

from . import accuracy, analyse, presets, report, reproduce, run, schema, sweep


def _register_serve(sub) -> None:
    from ..service.serve import register

    register(sub)


# the order of ``foamlab --help``
COMMANDS = (run.register, presets.register, schema.register, _register_serve,
            accuracy.register, sweep.register, report.register, analyse.register,
            reproduce.register)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    ap = argparse.ArgumentParser(prog="foamlab", description="A simulation lab for wet foams.")
    ap.add_argument("--version", action="version", version=f"foamlab {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    for register in COMMANDS:
        register(sub)
    return ap


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    """The parser :func:`main` uses, built once per process (8 ms a build: a script or
    test that calls :func:`main` many times pays it once). Its defaults do not depend on
    the environment, and parsing does not change it."""
    return build_parser()


def main(argv=None) -> int:
    from ..engine.parallel import MINIMA_ERROR

    if MINIMA_ERROR:  # an engine setting from the environment that no run could use
        print(f"foamlab: {MINIMA_ERROR}", file=sys.stderr)
        return 2
    ap = _parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
