"""CLI group: phevcal runs -- the runs recorded in the tracking store."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors

app = typer.Typer(help="Runs recorded in the tracking store.", no_args_is_help=True)

DB_OPT = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db).")


@app.command("list")
@handle_errors
def list_(
    stage: Optional[str] = typer.Option(None, "--stage", help="Only runs of this stage."),
    status: Optional[str] = typer.Option(None, "--status", help="running | finished | failed | interrupted"),
    limit: int = typer.Option(50, "--limit", help="At most this many (newest first); 0 = all."),
    db: Optional[Path] = DB_OPT,
    as_json: bool = JSON_OPT,
):
    """List runs, newest first."""
    from phevcal.tracking import STATUSES, open_existing

    if status is not None and status not in STATUSES:
        from phevcal.errors import PhevcalError
        raise PhevcalError(f"unknown run status '{status}'", channel="--status", fix=f"use one of {list(STATUSES)}")
    st = open_existing(db)
    runs = [] if st is None else st.list_runs(stage=stage, status=status, limit=limit or None)
    result = {"db": str(st.path) if st else str(db or ""), "runs": runs}

    def human(res):
        if not res["runs"]:
            typer.echo("no runs recorded yet")
            return
        typer.echo(f"{'id':>5s}  {'stage':16s} {'status':11s} {'started (UTC)':26s} input_hash")
        for r in res["runs"]:
            typer.echo(f"{r['id']:5d}  {r['stage'][:16]:16s} {r['status']:11s} {r['started_at'][:26]:26s} "
                       f"{(r['input_hash'] or '-')[:16]}")

    emit(result, as_json, human)


@app.command("show")
@handle_errors
def show(run_id: str = typer.Argument(..., help="Run id (see 'phevcal runs list')."),
         db: Optional[Path] = DB_OPT, as_json: bool = JSON_OPT):
    """Show one run: params, metrics, artifacts, lineage."""
    from phevcal.errors import PhevcalError
    from phevcal.tracking import open_existing

    st = open_existing(db)
    if st is None:
        raise PhevcalError(f"no run {run_id}: there is no tracking store yet", fix="run a stage first, or pass --db")
    run = st.get_run(run_id)

    def human(r):
        typer.echo(f"run {r['id']}  {r['stage']}  {r['status']}  {r['started_at']} -> {r['ended_at'] or '...'}")
        typer.echo(f"  argv: {' '.join(r['argv'])}")
        typer.echo(f"  git {r['git_rev'] or '-'}  host {r['host']}  input_hash {r['input_hash'] or '-'}")
        if r.get("error"):
            typer.echo(f"  error: {r['error']}")
        typer.echo("  params:")
        for k, v in r["params"].items():
            typer.echo(f"    {k} = {v}")
        if r["metrics"]:
            typer.echo("  metrics:")
            for m in r["metrics"]:
                step = "" if m["step"] is None else f" [step {m['step']}]"
                typer.echo(f"    {m['key']} = {m['value']}{step}")
        for a in r["artifacts"]:
            typer.echo(f"  wrote {a['kind']}: {a['path']}  {(a['sha256'] or '')[:16]}")
        for ln in r["lineage"]:
            typer.echo(f"  read {ln['kind'] or 'artifact'}: {ln['path'] or ''}  {(ln['artifact_sha256'] or '')[:16]}")

    emit(run, as_json, human)
