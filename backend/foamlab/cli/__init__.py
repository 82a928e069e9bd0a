"""The ``foamlab`` command line (:mod:`.main` builds the parser; each command registers)."""

from __future__ import annotations

from .main import build_parser, main

__all__ = ["build_parser", "main"]
