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

    if preset and path is not None:
        raise ValueError(f"give SCENE.json or --preset NAME, not both (got {path!r} and "
                         f"--preset {preset})")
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
        text = p.read_text()
        if not text.strip():
            raise ValueError(f"{path}: the file is empty (a scene is a JSON object; "
                             "`foamlab presets quick` prints one)")
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} "
                         f"column {exc.colno})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file") from None


class ProgressBar:
    """A one-line progress bar on a terminal (stderr); silent otherwise. Stages are numbered
    from 1, as the dashboard numbers them ("stage 2/3" with ``stages``, their count)."""

    def __init__(self, enabled: bool, stages: int | None = None):
        self.enabled = enabled
        self.stages = stages
        self.t0 = time.perf_counter()

    def line(self, d: dict, elapsed: float) -> str:
        """The bar's text for a progress frame ``d`` (its ``stage`` counts from 0)."""
        p = d["progress"]
        eta = f"{elapsed * (1 - p) / p:6.0f}s" if p > 1e-3 else "     ?"
        bar = "#" * int(30 * p) + "-" * (30 - int(30 * p))
        stage = f"{d['stage'] + 1}" + (f"/{self.stages}" if self.stages else "")
        return (f"[{bar}] {100 * p:5.1f}%  stage {stage}  N={d['N']:<7d} "
                f"t*={d['t_star']:<9.4g} {elapsed:6.0f}s elapsed, ~{eta} left ")

    def update(self, d: dict) -> None:
        if not self.enabled:
            return
        sys.stderr.write("\r" + self.line(d, time.perf_counter() - self.t0))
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


def claim_out(out: Path, force: bool, owned: tuple[str, ...] | None = None) -> str | None:
    """Make ``out`` ready for a new run folder: refuse one that is not empty (the message,
    for exit 2) unless ``force``; with ``force`` remove only the files foamlab writes there
    and keep the rest: the command's ``owned`` file names, or by default a run folder's
    (:func:`foamlab.io.rundir.clear_run_folder`: a stale report.html too)."""
    from ..io.rundir import clear_run_folder

    if not out.is_dir() or not any(out.iterdir()):
        return None
    if not force:
        names = sorted(p.name for p in out.iterdir())
        shown = ", ".join(names[:5]) + (f", ... ({len(names)} entries)" if len(names) > 5
                                         else "")
        return (f"--out {str(out)!r} is not empty ({shown}); give --force to replace the "
                "files foamlab wrote there, or choose another --out")
    if owned is None:
        clear_run_folder(out)
    else:
        for name in owned:
            (out / name).unlink(missing_ok=True)
    return None
