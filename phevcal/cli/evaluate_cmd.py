"""CLI: phevcal evaluate (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Compare energy-management strategies on a cycle. [not built yet]"""
    not_built("evaluate", 6)
