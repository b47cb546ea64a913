"""CLI: phevcal run (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Run a pipeline definition, skipping unchanged stages. [not built yet]"""
    not_built("run", 7)
