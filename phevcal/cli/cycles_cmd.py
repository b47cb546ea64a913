"""CLI: phevcal cycles (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """List the built-in drive cycles. [not built yet]"""
    not_built("cycles", 2)
