"""The ``foamlab`` parser: one module per command registers its subcommand.

Exit codes are those of :mod:`.common`. ``serve`` is registered by the service
(:mod:`foamlab.service.serve`, imported when the parser is built), the only command that
imports the service.
"""

from __future__ import annotations

import argparse
import functools
import re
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


# a value that argparse would take for an option: "-1e-3", "-2", "-.5", "-1e-3,1e-4"
_NEGATIVE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,.*)?$")


def _subparsers(ap: argparse.ArgumentParser) -> dict:
    for action in ap._actions:  # (argparse has no public accessor for them)
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _negative_values_joined(ap: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--tols -1e-3`` as ``--tols=-1e-3``. argparse reads a token that starts with "-"
    as an option unless it looks like a plain negative number ("-1e-3" does not), and then
    says only "expected one argument"; joined, the value reaches the command's own check,
    which names the option and the reason (a tolerance must lie in (0, 1), ...). Only the
    options of the named command that take a value are joined."""
    subs = _subparsers(ap)
    out, sub = [], None
    for tok in argv:
        if out and sub is not None and _NEGATIVE.match(tok):
            action = sub._option_string_actions.get(out[-1])
            if action is not None and action.nargs != 0 and "=" not in out[-1]:
                out[-1] = f"{out[-1]}={tok}"
                continue
        if sub is None and tok in subs:
            sub = subs[tok]
        out.append(tok)
    return out


def main(argv=None) -> int:
    from ..engine.parallel import MINIMA_ERROR

    if MINIMA_ERROR:  # an engine setting from the environment that no run could use
        print(f"foamlab: {MINIMA_ERROR}", file=sys.stderr)
        return 2
    ap = _parser()
    try:
        args = ap.parse_args(_negative_values_joined(
            ap, list(sys.argv[1:] if argv is None else argv)))
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
