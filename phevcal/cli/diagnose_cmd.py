"""CLI: phevcal diagnose (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Trace the physics residual to missing effects and add them to the plant. [not built yet]"""
    not_built("diagnose", 5)
