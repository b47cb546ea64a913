"""CLI: phevcal calibrate (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Fit the physics parameters to a dataset. [not built yet]"""
    not_built("calibrate", 4)
