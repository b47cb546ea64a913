"""CLI: phevcal ingest (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Ingest dyno logs into a validated, versioned dataset. [not built yet]"""
    not_built("ingest", 3)
