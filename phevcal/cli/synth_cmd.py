"""CLI: phevcal synth (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Drive a cycle on the virtual test vehicle and write a dyno log. [not built yet]"""
    not_built("synth", 2)
