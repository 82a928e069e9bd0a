"""Command line: ``foamlab run SCENE.json --out DIR`` and friends (SPEC §6).

Exit codes: 0 success; 1 the run failed (for example the step-size floor); 2 invalid input
(the message names the field).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _fail(msg: str, code: int = 2) -> int:
    print(f"foamlab: error: {msg}", file=sys.stderr)
    return code


def read_scene_arg(path: str, preset: str | None):
    """The scene dict from a file or a preset name; raises ValueError with a message."""
    from ..scene.presets import get_preset

    if preset:
        try:
            return get_preset(preset)
        except KeyError as exc:
            raise ValueError(str(exc).strip("'\"")) from None
    if path is None:
        raise ValueError("give SCENE.json or --preset NAME")
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scene file {path!r} not found")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} "
                         f"column {exc.colno})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file") from None


class ProgressBar:
    """A one-line progress bar on a terminal (stderr); silent otherwise."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def update(self, d: dict) -> None:
        if not self.enabled:
            return
        p = d["progress"]
        el = time.perf_counter() - self.t0
        eta = f"{el * (1 - p) / p:6.0f}s" if p > 1e-3 else "     ?"
        bar = "#" * int(30 * p) + "-" * (30 - int(30 * p))
        sys.stderr.write(f"\r[{bar}] {100 * p:5.1f}%  stage {d['stage']}  N={d['N']:<7d} "
                         f"t*={d['t_star']:<9.4g} {el:6.0f}s elapsed, ~{eta} left ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def scene_and_out(args):
    """The validated scene (file or --preset) and the --out folder of a command; on bad input
    prints why (naming the field) and returns ``(None, None)``."""
    from ..scene import SceneError, load_scene

    try:
        scene = load_scene(read_scene_arg(args.scene, args.preset))
    except SceneError as exc:
        for loc, msg in exc.errors:
            print(f"foamlab: invalid scene: {loc}: {msg}", file=sys.stderr)
        return None, None
    except ValueError as exc:
        _fail(str(exc))
        return None, None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        _fail(f"--out {args.out!r} exists and is not a folder")
        return None, None
    return scene, out


def cmd_run(args) -> int:
    from ..io.rundir import RunWriter
    from ..runner import stream

    scene, out = scene_and_out(args)
    if scene is None:
        return 2
    writer = RunWriter(out, scene.model_dump(mode="json"))
    bar = ProgressBar(sys.stderr.isatty() and not args.quiet)
    summary = {}
    try:
        for fr in stream(scene):
            if fr.kind == "progress":
                bar.update(fr.data)
            elif fr.kind == "done":
                summary = fr.data
            writer.add(fr)
    except KeyboardInterrupt:
        bar.close()
        writer.finish({"ok": False, "stop_reason": "interrupted"})
        return _fail("interrupted; partial results are in " + str(out), 130)
    bar.close()
    msg = summary.get("message")
    if not args.quiet:
        print(f"{scene.name}: {summary['stop_reason']} after {summary['wall_s']:.1f} s, "
              f"N {summary['n_initial']} -> {summary['n_final']}, t* = "
              f"{summary['t_star_end']:.4g}; results in {out}")
    if msg:
        print(f"foamlab: {msg}", file=sys.stderr)
    return 0 if summary.get("ok", False) else 1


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


def cmd_schema(args) -> int:
    from ..scene import scene_schema

    print(json.dumps(scene_schema(), indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    ap = argparse.ArgumentParser(prog="foamlab", description="A simulation lab for wet foams.")
    ap.add_argument("--version", action="version", version=f"foamlab {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scene and write its results to a folder")
    r.add_argument("scene", nargs="?", help="scene JSON file")
    r.add_argument("--preset", help="run a named preset instead of a file")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--quiet", action="store_true", help="no progress bar or final line")
    r.set_defaults(func=cmd_run)

    p = sub.add_parser("presets", help="list the named scenes, or print one")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_presets)

    s = sub.add_parser("schema", help="print the scene JSON Schema")
    s.set_defaults(func=cmd_schema)

    # further subcommands register here (each lives in its own module)
    for register in _EXTRA_COMMANDS:
        register(sub)
    return ap


_EXTRA_COMMANDS: list = []

from ..service.serve import register as _register_serve  # noqa: E402  (foamlab serve)

_EXTRA_COMMANDS.append(_register_serve)

from ..studies.accuracy import register as _register_accuracy  # noqa: E402  (foamlab accuracy)

_EXTRA_COMMANDS.append(_register_accuracy)

from ..io.report import register as _register_report  # noqa: E402  (foamlab report)

_EXTRA_COMMANDS.append(_register_report)


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
