"""Where a result came from: versions, machine, commit (docs/model.md §6 summary.json)."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The source checkout's commit when foamlab runs from one (editable installs)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


@lru_cache(maxsize=1)
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def threads() -> int | None:
    """The thread count of the engine's kernels in this thread now (scene
    ``resources.threads`` while a run is going on), None when numba is not loaded."""
    import sys

    if sys.modules.get("numba") is None:
        return None
    from .engine.parallel import threads as engine_threads

    return int(engine_threads())


def threading_layer() -> str | None:
    """The threading layer of the engine's threaded kernels ("tbb" or "omp": the speed of a
    run on several threads, never its results), None when numba is not loaded."""
    import sys

    if sys.modules.get("numba") is None:
        return None
    from .engine.parallel import threading_layer as layer

    return layer()


@lru_cache(maxsize=1)
def _fixed() -> tuple[tuple, tuple]:
    """What a process cannot change while it lives: the versions and the machine (read
    once: the package metadata and ``platform.platform()`` cost milliseconds a call)."""
    versions = (("foamlab", _version("foamlab")), ("git_commit", git_commit()),
                ("python", platform.python_version()), ("numpy", _version("numpy")),
                ("numba", _version("numba")), ("scipy", _version("scipy")))
    machine = (("platform", platform.platform()), ("cpu", cpu_model()),
               ("cores", os.cpu_count()), ("hostname", platform.node()))
    return versions, machine


def provenance() -> dict:
    versions, machine = _fixed()
    return {**dict(versions), "threads": threads(), "threading_layer": threading_layer(),
            "machine": dict(machine)}
