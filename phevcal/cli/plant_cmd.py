"""CLI group: phevcal plant (not built yet)."""

from __future__ import annotations

import typer

from phevcal.cli.common import handle_errors, not_built

app = typer.Typer(help="Versioned hybrid plants. [not built yet]", no_args_is_help=True)


@app.command("list")
@handle_errors
def list_():
    """List them. [not built yet]"""
    not_built("plant list", 4)


@app.command("show")
@handle_errors
def show(ref: str):
    """Show one. [not built yet]"""
    not_built("plant show", 4)
