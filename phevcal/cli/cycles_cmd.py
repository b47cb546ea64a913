"""CLI: phevcal cycles -- list the built-in drive cycles (or describe one / a CSV file)."""

from __future__ import annotations

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors


@handle_errors
def command(
    cycle: str = typer.Argument(None, help="A cycle name or a CSV path (time_s,speed_mps) to describe; "
                                           "omit to list the built-ins."),
    as_json: bool = JSON_OPT,
):
    """List the built-in drive cycles (samples, duration, distance, speeds)."""
    from phevcal.cycles import list_cycles, load_cycle

    names = [cycle] if cycle else list_cycles()
    rows = [load_cycle(n).summary() for n in names]
    result = {"cycles": rows}

    def human(res):
        typer.echo(f"{'name':8s} {'samples':>7s} {'duration_s':>10s} {'distance_km':>11s} "
                   f"{'vmax_kmh':>8s} {'vmean_kmh':>9s}  description")
        for r in res["cycles"]:
            typer.echo(f"{r['name']:8s} {r['samples']:7d} {r['duration_s']:10.0f} {r['distance_km']:11.3f} "
                       f"{r['max_speed_kmh']:8.1f} {r['mean_speed_kmh']:9.1f}  {r['description']}")

    emit(result, as_json, human)
