"""CLI: phevcal calibrate -- least-squares fit of the physical parameters to a dataset's logs."""

from __future__ import annotations

import sys

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


def _human(r):
    typer.echo(f"calibration on {r['dataset']}: {len(r['train_tests'])} training tests, "
               f"{len(r['held_out_tests'])} held out")
    for g in r["groups"]:
        eb, ea = g["error_before"], g["error_after"]
        ho = ""
        if ea.get("held_out"):
            ho = f"; held-out RMSE {eb['held_out']['rmse']:.4g} -> {ea['held_out']['rmse']:.4g}"
        typer.echo(f"  {g['group']:14s} ({g['n_rows']} rows) train RMSE {eb['train']['rmse']:.4g} -> "
                   f"{ea['train']['rmse']:.4g} {g['unit']}{ho}")
        for p, rec in g["parameters"].items():
            typer.echo(f"      {p:34s} {rec['nominal']:12.5g} -> {rec['value']:12.5g} +- {rec['std_err']:.3g}"
                       f"{'' if rec['applied'] else '   (reported, not applied)'}")
    for s in r["skipped"]:
        typer.echo(f"  skipped {s['group']}: {s['reason']}")
    p = r["plant"]
    typer.echo(f"wrote plant {p['name']}@{p['version']} (calibrated physics, no residual models)")


@handle_errors
def command(
    dataset: str = typer.Option(..., "--dataset", help="dataset NAME, NAME@VERSION or path"),
    vehicle: str = typer.Option("paper_phev", "--vehicle", help="nominal parameter set (name or TOML)"),
    groups: str = typer.Option(None, "--groups", help="comma list (default: all the logs identify)"),
    split: str = typer.Option(None, "--split", help="e.g. 'train=nedc;validation=udds,hwfet,us06;test=wltc'"),
    name: str = typer.Option(None, "--name", help="plant to write (default <dataset>-calibrated)"),
    dt_s: float = typer.Option(1.0, "--dt-s"),
    as_json: bool = JSON_OPT,
):
    """Fit the physics parameters to a dataset."""
    from phevcal.calibrate import GROUPS, apply_calibration, calibrate
    from phevcal.calibrate.thermal import calibrate_sensor, calibrate_thermal
    from phevcal.errors import PhevcalError
    from phevcal.ingest.dataset import load_dataset
    from phevcal.plant import save_plant
    from phevcal.residual.targets import cycle_of, parse_split, to_step
    from phevcal.tracking import Store
    from phevcal.vehicles import VehicleParams, load_vehicle

    ds = load_dataset(dataset)
    veh = load_vehicle(vehicle)
    smap = parse_split(split)
    frames = {tid: to_step(ds.frame(tid), dt_s) for tid in ds.tests}
    splits = {tid: smap.get(cycle_of(ds, tid) or "") for tid in ds.tests}
    train = [tid for tid in ds.tests if splits[tid] == "train"]
    held = [tid for tid in ds.tests if splits[tid] in ("validation", "test")]
    if not train:
        raise PhevcalError("no training tests in the dataset", file=ds.path, channel="split",
                           fix="NEDC-like tests train by default; pass --split 'train=<cycles>'")
    gl = [g.strip() for g in groups.split(",")] if groups else None
    vdict = veh.to_dict()
    static = [g for g in (gl or list(GROUPS) + ["thermal"]) if g != "thermal"]
    cal = calibrate(vdict["spec"], [frames[t] for t in train], [frames[t] for t in held], groups=static,
                    engine_map=veh.engine_map, progress=log)
    if gl is None or "thermal" in gl:
        veh_stage = VehicleParams.from_dict(apply_calibration(vdict, cal))
        th = calibrate_thermal(veh_stage, ds, train, held, frames, dt_s=dt_s, progress=log)
        if th.get("skipped"):
            cal["skipped"].append(th["skipped"])
        else:
            cal["groups"].append(th)
            cal["parameters"].update(th["parameters"])
            # the coolant sensor lag, with the thermal parameters just fitted held
            veh_th = VehicleParams.from_dict(apply_calibration(vdict, cal))
            sen = calibrate_sensor(veh_th, ds, train, held, frames, dt_s=dt_s, progress=log)
            if sen.get("skipped"):
                cal["skipped"].append(sen["skipped"])
            else:
                cal["groups"].append(sen)
                cal["parameters"].update(sen["parameters"])
    if not cal["groups"]:
        why = "; ".join(f"{x['group']}: {x['reason']}" for x in cal["skipped"])
        raise PhevcalError(f"no parameter group is identifiable from these logs ({why})", file=ds.path,
                           fix="ingest logs with the engine channels (see docs/CHANNELS.md)")
    applied = apply_calibration(vdict, cal)
    try:
        VehicleParams.from_dict(applied)
    except PhevcalError as e:
        raise PhevcalError(f"the calibrated parameters are not a valid vehicle: {e.message}", channel=e.channel,
                           fix="calibrate fewer groups (--groups) or check the logs") from None
    record = {"dataset": ds.ref, "dataset_hash": ds.hash, "vehicle": vehicle, "train_tests": train,
              "held_out_tests": held, "dt_s": dt_s, **cal,
              "method": "scipy.optimize.least_squares (trf); std_err from s^2 (J^T J)^-1 at the optimum"}
    pname = name or f"{ds.name}-calibrated"
    with Store() as st:
        rid = st.start_run("calibrate", {"dataset": ds.ref, "vehicle": vehicle, "groups": gl, "split": split,
                                         "dt_s": dt_s}, sys.argv)
        try:
            plant = save_plant(pname, applied, calibration=record, dt_s=dt_s,
                               lineage={"dataset": ds.ref, "dataset_hash": ds.hash, "calibrate_run": rid,
                                        "vehicle": vehicle, "kind": "calibrated physics"})
            for g in cal["groups"]:
                for when in ("before", "after"):
                    for part in ("train", "held_out"):
                        e = g[f"error_{when}"].get(part)
                        if e:
                            st.log_metric(rid, f"{g['group']}.{part}.rmse_{when}", e["rmse"])
                for p, rec in g["parameters"].items():
                    st.log_metric(rid, f"param.{p}", rec["value"])
            st.log_artifact(rid, "plant", plant["path"], plant["content_hash"])
            st.add_lineage(rid, ds.hash, ds.path, "dataset")
            st.finish_run(rid, "finished")
        except BaseException as e:
            st.finish_run(rid, "failed", error=f"{type(e).__name__}: {e}"[:2000])
            raise
    record["plant"] = {"name": plant["name"], "version": plant["version"], "path": plant["path"]}
    record["run_id"] = rid
    emit(record, as_json, _human)
