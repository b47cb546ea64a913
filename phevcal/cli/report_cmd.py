"""CLI: phevcal report -- the HTML report of a pipeline run, from the tracking store and artifacts."""

from __future__ import annotations

import re
from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors


def print_headline(head: dict) -> None:
    if not head.get("table"):
        return
    from phevcal.report.sections import fmt
    typer.echo(f"\n{head['table']}:")
    cols = head["columns"]
    rows = [[c if isinstance(c, str) else fmt(c) for c in r] for r in head["rows"]]
    w = [max(len(str(c)), *(len(str(r[i])) for r in rows)) if rows else len(str(c)) for i, c in enumerate(cols)]
    typer.echo("  ".join(str(c).ljust(w[i]) for i, c in enumerate(cols)))
    for r in rows:
        typer.echo("  ".join(str(v).ljust(w[i]) for i, v in enumerate(r)))


@handle_errors
def command(
    run: int = typer.Option(None, "--run", help="Pipeline run id (phevcal runs list); default: the latest."),
    pipeline: str = typer.Option(None, "--pipeline", help="The latest run of this pipeline (e.g. demo, paper)."),
    out: Path = typer.Option(None, "--out", help="Output directory (default artifacts/reports/<pipeline>)."),
    compare: list[str] = typer.Option(None, "--compare", help="A,B: two run ids (or plant:NAME@vN): an HTML "
                                      "report of their metrics side by side, with units, instead (the same "
                                      "numbers as 'phevcal gc --compare A,B')."),
    db: Path = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Build the HTML report (figures embedded, opens offline) and its PNG figures from the tracking store.

    Each section (dataset, Fig. 8, Table 2 / Fig. 13-15, diagnosis, Fig. 16, Table 4 / Fig. 17,
    Table 5 / Fig. 18, Fig. 20, Table 6 / Fig. 21, SIL) is filled when its data exists and says
    which stage is missing when it does not.
    """
    from phevcal.errors import PhevcalError
    from phevcal.report.build import build_report
    from phevcal.tracking import open_existing

    if run is not None and pipeline:
        raise PhevcalError("give --run or --pipeline, not both", fix="drop one of them")
    st = open_existing(db)
    if st is None:
        raise PhevcalError("no tracking store yet", file=db or "artifacts/phevcal.db",
                           fix="run 'phevcal demo' or 'phevcal run pipelines/paper.toml' first")
    if compare:
        from phevcal.cli.gc_cmd import compare_runs, print_compare
        from phevcal.hashing import sha256_file
        from phevcal.paths import artifacts_root
        from phevcal.report.compare import build_compare_report
        ids = [x for c in compare for x in c.split(",") if x]
        if len(ids) != 2:
            raise PhevcalError("--compare takes two run ids or plant versions",
                               fix="phevcal report --compare 12,15  (or --compare plant:hybrid@v1,plant:hybrid@v2)")
        cmp = compare_runs(st, ids[0], ids[1])
        safe = "-".join(re.sub(r"[^A-Za-z0-9_.@-]+", "_", x) for x in ids)
        info = build_compare_report(cmp, out or artifacts_root() / "reports" / f"compare-{safe}")
        import sys
        info["run_id"] = st.record_run(
            "report", params={"compare": ids, "out": str(out) if out else None}, argv=["phevcal", *sys.argv[1:]],
            metrics={"metrics_compared": len(info["metrics"])},
            artifacts=[("report", info["html"], sha256_file(info["html"]))])

        def human_cmp(i):
            print_compare(i)
            typer.echo(f"\ncompare report: {i['html']}")
        emit(info, as_json, human_cmp)
        return
    import sys

    from phevcal.hashing import sha256_file
    info = build_report(st, pipeline_run=run, pipeline_name=pipeline, out_dir=out)
    info["run_id"] = st.record_run(
        "report", params={"run": run, "pipeline": pipeline, "out": str(out) if out else None,
                          "report_of": info["pipeline_run"]}, argv=["phevcal", *sys.argv[1:]],
        metrics={"sections_filled": info["sections_filled"], "figures": len(info["figures"])},
        artifacts=[("report", info["html"], sha256_file(info["html"]))])

    def human(i):
        typer.echo(f"report: {i['html']}  ({i['sections_filled']} of {len(i['sections'])} sections with data, "
                   f"{len(i['figures'])} figures as PNG in {Path(i['html']).parent / 'figures'})")
        if i.get("run_status") not in (None, "finished"):
            from phevcal.report.sections import STEP_STATUS
            typer.echo(f"pipeline run {i['pipeline_run']} is {i['run_status']}: stages that finished are shown")
            for s in i.get("steps") or []:
                typer.echo(f"  {s['name']:<20} {STEP_STATUS.get(s['status'] or '', s['status'])}")
        for s in i["sections"]:
            typer.echo(f"  [{'x' if s['filled'] else ' '}] {s['title']}" + ("" if s["filled"] else f" -- {s['missing']}"))
        print_headline(i["headline"])
    emit(info, as_json, human)
