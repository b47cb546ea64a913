"""CLI: phevcal run PIPELINE -- run a pipeline definition, skipping unchanged stages."""

from __future__ import annotations

from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log

# shown under 'phevcal run --help' (and 'exit_code' below is what gives them)
EPILOG = ("Exit codes: 0 every stage ran or was unchanged (also --dry-run). "
          "1 a stage failed (the run stops; earlier artifacts are intact), or a selected stage is blocked: "
          "with --only, its upstream stages have no finished run (status 'blocked'; run without --only, "
          "or run those stages first). "
          "2 a usage error (pipeline file not found or invalid, unknown stage, bad option). "
          "3 a stage is not built yet: the others ran, the pipeline is incomplete (status 'finished', "
          "the stage listed under not_available). "
          "130 / 143 interrupted by Ctrl-C / SIGTERM: the run is marked interrupted; "
          "the same command resumes it.")

STATUS_MARK = {"finished": "ran", "cached": "unchanged", "not_available": "NOT AVAILABLE",
               "blocked": "blocked", "failed": "FAILED", "interrupted": "INTERRUPTED",
               "excluded": "excluded", "not_reached": "not reached"}


def _split(values: list[str] | None) -> list[str]:
    out = []
    for v in values or []:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


def print_plan(plans: list[dict]) -> None:
    for p in plans:
        typer.echo(f"  {p['name']:<20} {p['action']:<14} {p['reason']}")


def print_summary(s: dict) -> None:
    typer.echo(f"pipeline '{s['pipeline']}' (run {s['run_id']}): {s['status']} in {s['seconds']:.1f} s")
    for p in s["steps"]:
        extra = p["error"] if p["status"] in ("failed", "not_available") and p["error"] else p["reason"]
        rid = f"run {p['run_id']}" if p["run_id"] else ""
        typer.echo(f"  {p['name']:<20} {STATUS_MARK.get(p['status'], p['status']):<14} {rid:<9} {extra}")
    if s.get("nothing_to_do"):
        typer.echo("nothing to do: every available stage is unchanged since its last finished run")
    if s["status"] == "blocked":
        typer.echo(f"blocked: {s['error']}")
    if s["not_available"]:
        typer.echo(f"not available yet: {', '.join(s['not_available'])} (the pipeline is incomplete)")
    if s["status"] == "failed":
        typer.echo(f"stopped: {s['error']} (artifacts of earlier stages are intact)")


def make_executor(executor: str, address: str | None, workers: int | None):
    from phevcal.pipeline.executors import get_executor
    return get_executor(executor, address=address, workers=workers)


def run_pipeline(pipeline: str, *, as_json: bool, dry_run: bool, only, force, db, executor="local",
                 address=None, workers=None, argv=None, emit_result: bool = True):
    """Shared by `phevcal run` and `phevcal demo`: returns (summary, exit code)."""
    from phevcal.pipeline.runner import Runner
    from phevcal.pipeline.spec import load_pipeline
    from phevcal.tracking import Store

    import os
    spec = load_pipeline(pipeline)
    if db is not None:       # the stages' own commands record into the same store as the runner
        os.environ["PHEVCAL_DB"] = str(Path(db).resolve())
    store = Store(db)
    ex = make_executor(executor, address, workers)

    def progress(i, n, name, what):
        log(f"[{i + 1}/{n}] {name}: {what}" if i >= 0 else f"      {name}: {what}")

    runner = Runner(spec, store, only=_split(only), force=_split(force), argv=argv,
                    progress=progress, executor=ex)
    if dry_run:
        plans = [p.to_dict() for p in runner.plan()]
        result = {"pipeline": spec.name, "path": str(spec.path), "dry_run": True, "steps": plans,
                  "would_run": [p["name"] for p in plans if p["action"] == "run"],
                  "not_available": [p["name"] for p in plans if p["action"] in ("not_available", "blocked")]}

        def human(r):
            typer.echo(f"pipeline '{r['pipeline']}' ({r['path']}) -- dry run, nothing executed:")
            print_plan(r["steps"])
            if not r["would_run"]:
                typer.echo("nothing would run")
        emit(result, as_json, human)
        return result, 0
    from phevcal.pipeline.signals import EXIT_SIGINT, EXIT_SIGTERM, describe, sigterm_as_interrupt
    try:
        with sigterm_as_interrupt():        # SIGTERM is handled like Ctrl-C
            try:
                summary = runner.run()
            finally:
                ex.shutdown()
    except KeyboardInterrupt as e:
        why = describe(e)
        log(f"interrupted ({why}): the pipeline run and the running stage are marked 'interrupted' in the "
            "tracking store; run the same command again to resume (finished stages are reused)")
        raise typer.Exit(code=EXIT_SIGTERM if why == "SIGTERM" else EXIT_SIGINT)
    if emit_result:
        emit(summary, as_json, print_summary)
    return summary, exit_code(summary)


def exit_code(summary: dict) -> int:
    """0 done; 1 a stage failed, or a selected stage is blocked (its upstream has no finished run);
    3 a stage is not built yet (the pipeline is incomplete). Usage errors are 2, Ctrl-C 130, SIGTERM 143."""
    if summary["status"] in ("failed", "blocked"):
        return 1
    if summary["not_available"]:
        return 3
    return 0


@handle_errors
def command(
    pipeline: str = typer.Argument(..., help="Pipeline TOML (e.g. pipelines/paper.toml) or a name under pipelines/."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Show what would run and why; run nothing."),
    only: list[str] = typer.Option(None, "--only", help="Run only this stage (repeat or comma-separate); "
                                   "its upstream outputs must exist already."),
    force: list[str] = typer.Option(None, "--force", help="Run this stage even if unchanged (repeatable)."),
    executor: str = typer.Option("local", "--executor", help="Where the wide work runs: local (process pool) or ray."),
    address: str = typer.Option(None, "--address", help="Ray cluster address (with --executor ray), e.g. ray://head:10001."),
    workers: int = typer.Option(None, "--workers", help="Local process-pool size (default: CPU count)."),
    db: Path = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Run a pipeline definition, skipping stages whose inputs, params and code are unchanged.

    Exit codes: see EPILOG (0 done, 1 failed or blocked, 2 usage, 3 not built, 130 / 143 interrupted).
    """
    import sys
    _, code = run_pipeline(pipeline, as_json=as_json, dry_run=dry_run, only=only, force=force, db=db,
                           executor=executor, address=address, workers=workers, argv=sys.argv)
    if code:
        raise typer.Exit(code=code)
