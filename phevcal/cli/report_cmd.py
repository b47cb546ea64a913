"""CLI: phevcal report (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Build the HTML report from the tracking store. [not built yet]"""
    not_built("report", 7)
