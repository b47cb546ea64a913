"""CLI: phevcal export (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Export a plant or policy as FMU or ONNX. [not built yet]"""
    not_built("export", 8)
