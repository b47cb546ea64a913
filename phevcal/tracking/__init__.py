"""The sqlite3 tracking store (runs, params, metrics, artifacts, lineage). See store.py."""

from phevcal.tracking.store import SCHEMA_VERSION, STATUSES, Store, git_revision, open_existing

__all__ = ["Store", "open_existing", "SCHEMA_VERSION", "STATUSES", "git_revision"]
