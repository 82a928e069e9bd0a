"""What every command shares: error exit codes, reading a scene (file or preset) and the
``--out`` folder, and the terminal progress bar.

Exit codes: 0 success; 1 the run failed (for example the step-size floor); 2 invalid input
(the message names the field); 130 interrupted.
"""

from __future__ import annotations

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
