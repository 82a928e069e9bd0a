"""Persistence of the lab: the data folder's database (:mod:`.db`: schema, the one writer
thread) and the repository over it (:mod:`.repo`: every SQL statement, the file layout)."""

from .db import (
    SCHEMA,
    SCHEMA_VERSION,
    TERMINAL,
    DataDirLock,
    StoreClosed,
    StoreDamaged,
    StoreUnavailable,
    check_database,
)
from .repo import DamagedFile, Store

__all__ = ["SCHEMA", "SCHEMA_VERSION", "TERMINAL", "DamagedFile", "DataDirLock", "Store",
           "StoreClosed", "StoreDamaged", "StoreUnavailable", "check_database"]
