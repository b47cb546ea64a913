"""CLI: phevcal sil (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Software-in-the-loop run of plant and controller over CAN. [not built yet]"""
    not_built("sil", 8)
