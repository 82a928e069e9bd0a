"""The Dockerfile's build steps name modules that exist (no Docker engine is needed to check
that the image's warm-up and command would import)."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

DOCKERFILE = Path(__file__).resolve().parents[1] / "Dockerfile"


def test_every_python_import_in_the_dockerfile_resolves():
    text = DOCKERFILE.read_text()
    found = re.findall(r"from (foamlab[\w.]*) import (\w+)", text)
    assert found, "the Dockerfile warms the numba cache through a foamlab import"
    for module, name in found:
        assert hasattr(importlib.import_module(module), name), f"{module}.{name}"


def test_the_image_command_is_a_registered_cli_command():
    from foamlab.cli import build_parser

    cmd = re.search(r'CMD \["foamlab", "(\w+)"', DOCKERFILE.read_text()).group(1)
    choices = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert cmd in choices
