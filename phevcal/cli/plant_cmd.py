"""CLI group: phevcal plant list | show | create."""

from __future__ import annotations

from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log

app = typer.Typer(help="Versioned hybrid plants (physics + declared effects + residual models).",
                  no_args_is_help=True)


@app.command("list")
@handle_errors
def list_(as_json: bool = JSON_OPT):
    """List every version of every plant."""
    from phevcal.plant import list_plants

    rows = list_plants()

    def human(res):
        rows = res["plants"]
        if not rows:
            typer.echo("no plants (make one with 'phevcal plant create' or 'phevcal fit-residual')")
        for r in rows:
            typer.echo(f"{r['name']}@{r['version']}  targets={','.join(r.get('targets') or []) or '-'}  "
                       f"created={r.get('created_utc')}  {r['path']}")

    emit({"plants": rows}, as_json, human)


@app.command("show")
@handle_errors
def show(ref: str = typer.Argument(..., help="NAME, NAME@VERSION or a plant directory"),
         as_json: bool = JSON_OPT):
    """Show one plant version (hashes checked first)."""
    from phevcal.plant import read_plant

    info = read_plant(ref)
    m = info["manifest"]
    res = {"name": m["name"], "version": m["version"], "path": info["path"], "created_utc": m.get("created_utc"),
           "content_hash": m.get("content_hash"), "files": m["files"], "dt_s": info["plant"].get("dt_s"),
           "coolant_heat": info["plant"].get("coolant_heat", "physics"),
           "vehicle": (info["vehicle"].get("spec") or info["vehicle"]).get("name"), "effects": info["effects"],
           "residuals": info["residual_specs"], "calibration": info["calibration"],
           "metrics": info["metrics"], "lineage": info["lineage"], "migrations": info.get("migrations", [])}

    def human(r):
        typer.echo(f"plant {r['name']}@{r['version']}  ({r['path']})")
        typer.echo(f"  created {r['created_utc']}  content {r['content_hash'][:16]}  dt_s={r['dt_s']}"
                   f"  coolant heated by: {'the corrected fuel' if r['coolant_heat'] == 'corrected_fuel' else 'the physics fuel'}")
        typer.echo(f"  vehicle: {r['vehicle']}   declared effects: {len(r['effects'])}")
        for mg in r["migrations"]:
            typer.echo(f"  migrated: {mg['field']} = {mg['value']:g} (not in the stored parameters: {mg['reason']})")
        for t, s in r["residuals"].items():
            typer.echo(f"  residual {t}: {s['family']}  M={s['n_history']}  features={', '.join(s['features'])}")
        if r["calibration"]:
            typer.echo(f"  calibrated parameters: {', '.join(r['calibration'].get('parameters', {}))}")
        cmp_ = r["metrics"].get("comparison") or []
        for rec in cmp_:
            if rec["split"] == "test" and rec["mode"] == "free_run":
                typer.echo(f"  test free-run {rec['target']:8s} {rec['model']:12s} MAE {rec['mae']:.4g} {rec['unit']}")
        typer.echo(f"  lineage: {r['lineage']}")

    emit(res, as_json, human)


@app.command("create")
@handle_errors
def create(name: str = typer.Option("physics", "--name", help="plant name"),
           vehicle: str = typer.Option("paper_phev", "--vehicle", help="vehicle name or TOML path"),
           calibration: Path = typer.Option(None, "--calibration", exists=True, dir_okay=False,
                                            help="calibration JSON: what 'phevcal calibrate --json' prints (its 'parameters' are applied)"),
           dt_s: float = typer.Option(1.0, "--dt-s", help="plant step (s)"),
           as_json: bool = JSON_OPT):
    """Write a physics-only plant (no residual models) so that later stages can use --plant NAME."""
    import json

    from phevcal.calibrate import apply_calibration
    from phevcal.plant import save_plant
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle(vehicle)
    cal = None
    vdict = veh.to_dict()
    if calibration is not None:
        cal = json.loads(calibration.read_text())
        vdict = apply_calibration(vdict, cal)
    r = save_plant(name, vdict, calibration=cal, dt_s=dt_s,
                   lineage={"vehicle": vehicle, "calibration_file": str(calibration) if calibration else None,
                            "kind": "physics-only"})
    log(f"{'reused' if r['reused'] else 'wrote'} plant {r['name']}@{r['version']} at {r['path']}")
    emit(r, as_json, lambda r: typer.echo(f"plant {r['name']}@{r['version']}"))
