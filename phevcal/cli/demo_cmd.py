"""CLI: phevcal demo (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Run the reduced paper pipeline on the embedded sample data. [not built yet]"""
    not_built("demo", 7)
