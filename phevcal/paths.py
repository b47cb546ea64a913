"""Where artifacts live: ``$PHEVCAL_HOME`` (default ``./artifacts``)."""

from __future__ import annotations

import os
from pathlib import Path


def artifacts_root() -> Path:
    return Path(os.environ.get("PHEVCAL_HOME", "artifacts"))


def default_db_path() -> Path:
    env = os.environ.get("PHEVCAL_DB")
    return Path(env) if env else artifacts_root() / "phevcal.db"
