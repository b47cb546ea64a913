"""CLI group: phevcal datasets -- the ingested datasets (artifacts/datasets/NAME/vN)."""

from __future__ import annotations

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors

app = typer.Typer(help="Ingested datasets.", no_args_is_help=True)


@app.command("list")
@handle_errors
def list_(as_json: bool = JSON_OPT):
    """List every version of every dataset."""
    from phevcal.ingest.dataset import list_datasets
    from phevcal.refs import kind_root

    rows = list_datasets()
    result = {"root": str(kind_root("datasets")), "datasets": rows}

    def human(res):
        if not res["datasets"]:
            typer.echo(f"no datasets under {res['root']}")
            return
        typer.echo(f"{'ref':28s} {'tests':>5s} {'rate_hz':>7s} {'created (UTC)':25s} hash")
        for d in res["datasets"]:
            typer.echo(f"{d['ref'][:28]:28s} {d['n_tests']:5d} {d['rate_hz']:7g} {str(d['created_at'])[:25]:25s} "
                       f"{d['hash'][:16]}")

    emit(result, as_json, human)


@app.command("show")
@handle_errors
def show(ref: str = typer.Argument(..., help="NAME, NAME@VERSION or a dataset directory."),
         as_json: bool = JSON_OPT):
    """Show one dataset: its manifest (tests, cycles, distances, fuel, warnings)."""
    from phevcal.ingest.dataset import load_dataset

    ds = load_dataset(ref)
    out = dict(ds.manifest)
    out["path"] = str(ds.path)

    def human(m):
        typer.echo(f"dataset {m['ref']}  {m['path']}  hash {m['hash'][:16]}  {m['rate_hz']:g} Hz  "
                   f"fuel density {m['fuel_density_gpl']:g} g/L")
        typer.echo(f"{'test':34s} {'cycle':>7s} {'reps':>4s} {'dur_s':>7s} {'km':>7s} {'L/100km':>7s} warnings")
        for t in m["tests"]:
            l100 = "-" if t["fuel_l_per_100km"] is None else f"{t['fuel_l_per_100km']:.2f}"
            km = "-" if t["distance_km"] is None else f"{t['distance_km']:.2f}"
            typer.echo(f"{t['id'][:34]:34s} {t['cycle'] or '-':>7s} {t['repetitions']:4d} {t['duration_s']:7.0f} "
                       f"{km:>7s} {l100:>7s} {len(t['warnings'])}")
            for w in t["warnings"]:
                typer.echo(f"    warning [{w['check']}] {w.get('channel') or ''} {w.get('rows') or ''} {w['message']}")
        typer.echo("channels: " + ", ".join(f"{k} [{u}]" for k, u in m["channel_units"].items()))

    emit(out, as_json, human)
