"""CLI: phevcal train-agent (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Train an RL-ECMS or conventional RL agent on a plant. [not built yet]"""
    not_built("train-agent", 6)
