"""CLI: phevcal gc (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Remove artifacts no run refers to. [not built yet]"""
    not_built("gc", 7)
