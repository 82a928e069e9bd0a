"""Persistence of the lab: the data folder's SQLite database and files (see :mod:`.db`)."""

from .db import SCHEMA, SCHEMA_VERSION, TERMINAL, Store

__all__ = ["SCHEMA", "SCHEMA_VERSION", "TERMINAL", "Store"]
