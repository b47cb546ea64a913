"""CLI: phevcal select-features (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """XGBoost + Pearson feature selection for a residual model. [not built yet]"""
    not_built("select-features", 4)
