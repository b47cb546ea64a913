"""CLI: phevcal demo -- the reduced paper pipeline (pipelines/demo.toml) on the sample logs in raw_data/."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log

DEMO_PIPELINE = "pipelines/demo.toml"


def _report_info(summary: dict, db=None) -> dict | None:
    """The report step's result (fresh or reused) of a pipeline summary."""
    from phevcal.tracking import Store
    for s in summary["steps"]:
        if s["stage"] == "report" and s["run_id"]:
            run = Store(db).get_run(s["run_id"])
            rp = (run.get("params") or {}).get("result_path")
            if rp and Path(rp).exists():
                return json.loads(Path(rp).read_text())
    return None


@handle_errors
def command(
    pipeline: str = typer.Option(DEMO_PIPELINE, "--pipeline", help="Pipeline file to run (default: the demo)."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
    address: str = typer.Option(None, "--address", help="Ray cluster address (with --executor ray)."),
    workers: int = typer.Option(None, "--workers", help="Local process-pool size (default: CPU count)."),
    force: list[str] = typer.Option(None, "--force", help="Rerun this stage even if unchanged (repeatable)."),
    db: Path = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Run the reduced paper pipeline on the sample logs in raw_data/ and build the report.

    Small RL budget, the full comparison otherwise (see pipelines/demo.toml). A second run reuses
    every unchanged stage. Ends by printing where the report is and the headline table.
    """
    import glob
    import sys

    from phevcal.cli.report_cmd import print_headline
    from phevcal.cli.run_cmd import print_summary, run_pipeline
    from phevcal.errors import PhevcalError

    if pipeline == DEMO_PIPELINE:
        if not Path(DEMO_PIPELINE).exists():
            raise PhevcalError("the demo pipeline is not here", file=DEMO_PIPELINE,
                               fix="run 'phevcal demo' from the root of the phevcal repository")
        if not glob.glob("raw_data/*.parquet"):
            raise PhevcalError("no sample logs in raw_data/", file="raw_data/",
                               fix="run it from the repository root; the sample is made by "
                                   "'python raw_data/make_sample.py'")
    summary, code = run_pipeline(pipeline, as_json=as_json, dry_run=False, only=None, force=force, db=db,
                                 executor=executor, address=address, workers=workers,
                                 argv=["phevcal", *sys.argv[1:]], emit_result=False)
    info = _report_info(summary, db)

    def human(r):
        print_summary(r)
        rep = r.get("report")
        if rep:
            typer.echo(f"\nreport: {rep['html']}")
            typer.echo(f"        ({rep['sections_filled']} of {len(rep['sections'])} sections with data; "
                       f"figures as PNG in {Path(rep['html']).parent / 'figures'})")
            print_headline(rep.get("headline") or {})
        else:
            log("no report was built (see the stages above)")
    emit({**summary, "report": info}, as_json, human)
    if code:
        raise typer.Exit(code=code)
