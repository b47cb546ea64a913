"""CLI: phevcal gc -- remove artifacts no run refers to; also the two-run comparison (compare_runs)."""

from __future__ import annotations

from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors
from phevcal.pipeline.gc import compare_runs  # noqa: F401  (re-exported for phevcal report --compare)


def print_compare(r: dict) -> None:
    from phevcal.report.sections import fmt
    a, b = r["a"], r["b"]
    typer.echo(f"A: {a.get('stage')} {a.get('id')}   B: {b.get('stage')} {b.get('id')}")
    w = max([len(m["metric"]) for m in r["metrics"]] + [6])
    u = max([len(m.get("unit") or "-") for m in r["metrics"]] + [4])
    typer.echo(f"{'metric':<{w}}  {'unit':<{u}}  {'A':>12}  {'B':>12}  {'B-A':>12}  {'B-A [%]':>8}")
    for m in r["metrics"]:
        typer.echo(f"{m['metric']:<{w}}  {m.get('unit') or '-':<{u}}  {fmt(m['a']):>12}  {fmt(m['b']):>12}  "
                   f"{fmt(m['diff']):>12}  {fmt(m['diff_pct'], 1):>8}")


@handle_errors
def command(
    dry_run: bool = typer.Option(False, "--dry-run", help="List what would be removed; remove nothing."),
    compare: list[str] = typer.Option(None, "--compare", help="Instead of collecting: compare two runs "
                                      "(ids) or plant versions (plant:NAME@vN), metrics side by side."),
    db: Path = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Remove artifacts no run refers to (datasets, plants, agents, stage results, reports, stale temp dirs)."""
    from phevcal.errors import PhevcalError
    from phevcal.pipeline.gc import collect_garbage
    from phevcal.tracking import open_existing

    st = open_existing(db)
    if st is None:
        raise PhevcalError("no tracking store: without it every artifact would look unreferenced",
                           file=db or "artifacts/phevcal.db", fix="pass --db / set PHEVCAL_DB to the store")
    if compare:
        ids = [x for c in compare for x in c.split(",") if x]
        if len(ids) != 2:
            raise PhevcalError("--compare takes two ids", fix="phevcal gc --compare 12,15")
        emit(compare_runs(st, ids[0], ids[1]), as_json, print_compare)
        return
    g = collect_garbage(st, dry_run=dry_run)

    def human(g):
        verb = "would remove" if g["dry_run"] else "removed"
        for x in g["remove"]:
            typer.echo(f"{verb} {x['kind']:<13} {x['path']}  ({x['bytes'] / 1e6:.2f} MB)")
        typer.echo(f"{verb} {len(g['remove'])} unreferenced artifacts, {g['bytes_freed'] / 1e6:.2f} MB; "
                   f"kept {len(g['keep'])} that runs refer to")
    emit(g, as_json, human)
