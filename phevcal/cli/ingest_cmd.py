"""CLI: phevcal ingest -- dyno logs into a validated, versioned dataset (and a run in the store)."""

from __future__ import annotations

import datetime as _dt
import sys
from pathlib import Path
from typing import List, Optional

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


@handle_errors
def command(
    files: List[Path] = typer.Argument(..., help="Log files: D3 .txt, .csv, .parquet, .mf4/.mdf."),
    name: str = typer.Option(..., "--name", "-n", help="Dataset name (artifacts/datasets/NAME/vN)."),
    fmt: Optional[str] = typer.Option(None, "--format", help="d3 | csv | parquet | mdf (default: by extension)."),
    mapping: Optional[str] = typer.Option(None, "--mapping", help="Channel mapping TOML (or built-in 'd3', "
                                                                  "'canonical'); default per format."),
    rate_hz: float = typer.Option(10.0, "--rate-hz", help="Resample every test to this rate (Hz)."),
    for_: List[str] = typer.Option([], "--for", help="A stage the dataset must serve (its required channels "
                                                     "are checked), e.g. fit-residual. Repeatable."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Ingest the good files, list the rejected ones."),
    max_gap_s: float = typer.Option(5.0, "--max-gap-s", help="Longest time gap / NaN run (s) that is "
                                                             "interpolated; longer is an error."),
    fuel_density_gpl: Optional[float] = typer.Option(None, "--fuel-density-gpl",
                                                     help="Fuel density for volumetric fuel flow (g/L); "
                                                          "default phevcal.units.GASOLINE_DENSITY_GPL."),
    db: Optional[Path] = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or "
                                                         "artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Ingest dyno logs into a validated, versioned dataset."""
    from phevcal.errors import PhevcalError
    from phevcal.ingest import IngestError, ingest
    from phevcal.tracking import Store

    argv = ["phevcal", *sys.argv[1:]] if sys.argv else None

    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")
    params = {"files": [str(f) for f in files], "name": name, "format": fmt, "mapping": mapping,
              "rate_hz": rate_hz, "for": list(for_), "skip_bad": skip_bad, "max_gap_s": max_gap_s,
              "fuel_density_gpl": fuel_density_gpl}
    # Open the store first so that a bad --db fails before any work; a new store file is only
    # created once the ingest has succeeded (a rejected input leaves everything as it was).
    from phevcal.paths import default_db_path
    db_path = Path(db) if db is not None else default_db_path()
    if db_path.exists():
        Store(db_path).close()
    try:
        res = ingest(files, name, fmt=fmt, mapping=mapping, rate_hz=rate_hz, for_stages=for_, skip_bad=skip_bad,
                     max_gap_s=max_gap_s, fuel_density_gpl=fuel_density_gpl, progress=log)
    except IngestError as e:
        for r in e.report:
            for p in r["problems"]:
                log(f"rejected {r['file']}: " + " ".join(
                    x for x in (p.get("channel") and f"channel '{p['channel']}':", p.get("rows") and f"{p['rows']}:",
                                p["message"]) if x))
        raise
    except PhevcalError:
        raise  # bad input: nothing written, nothing recorded
    except BaseException as e:  # Ctrl-C or a bug: nothing written (atomic), the run is recorded as such
        status = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
        with Store(db_path) as st:
            st.record_run("ingest", params=params, argv=argv, started_at=started, status=status,
                          error=f"{type(e).__name__}: {e}"[:2000])
        raise
    for r in res.rejected:
        log(f"skipped (--skip-bad) {r['line']}")
    m = res.manifest
    st = Store(db_path)
    try:
        metrics = dict(res.metrics)
        metrics["mb_per_s"] = metrics["bytes_in"] / 1e6 / metrics["seconds"] if metrics.get("seconds") else None
        run_id = st.record_run("ingest", params=params, argv=argv,
                               input_hash=m["hash"], started_at=started, metrics=metrics,
                               artifacts=[("dataset", str(res.path), m["hash"])],
                               lineage=[(s["sha256"], s["path"], "source") for s in res.sources])
    finally:
        st.close()
    out = dict(m)
    out["path"] = str(res.path)
    out["reused"] = res.reused
    out["run_id"] = run_id
    out["rejected"] = res.rejected

    def human(o):
        verb = "exists (identical inputs, nothing written)" if o["reused"] else "written"
        typer.echo(f"dataset {o['name']}@v{o['version']} {verb}: {o['path']}  hash {o['hash'][:16]}  run {run_id}")
        typer.echo(f"{'test':34s} {'cycle':>7s} {'reps':>4s} {'dur_s':>7s} {'km':>7s} {'L':>6s} {'L/100km':>7s} warn")
        for t in o["tests"]:
            f = lambda v, p: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
            typer.echo(f"{t['id'][:34]:34s} {t['cycle'] or '-':>7s} {t['repetitions']:4d} {t['duration_s']:7.0f} "
                       f"{f(t['distance_km'], 2):>7s} {f(t['fuel_l'], 3):>6s} {f(t['fuel_l_per_100km'], 2):>7s} "
                       f"{len(t['warnings'])}")
        for r in o["rejected"]:
            typer.echo(f"rejected: {r['line']}")

    emit(out, as_json, human)
