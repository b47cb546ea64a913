"""CLI: phevcal fit-residual (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built


@handle_errors
def command(ctx: typer.Context = None):
    """Fit residual models (svm|mlp|rnn|lstm) and write a hybrid plant. [not built yet]"""
    not_built("fit-residual", 4)
