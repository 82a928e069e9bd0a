"""Make ``foamlab`` importable from a source checkout that is not pip-installed."""

import sys
from pathlib import Path

try:  # pragma: no cover - depends on how the tree was installed
    import foamlab.engine.geometry  # noqa: F401
except ImportError:  # pragma: no cover
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "backend"))
