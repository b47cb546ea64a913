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


def thermal_paths(spec: str | None):
    """``--thermal-params``: None -> the default thermal group; 'a,b' -> those; '+a,+b' -> default plus."""
    from phevcal.calibrate.thermal import BOUNDS, PATHS
    from phevcal.errors import PhevcalError

    if not spec:
        return None
    names = [x.strip() for x in spec.split(",") if x.strip()]
    add = all(n.startswith("+") for n in names)
    paths = [n.lstrip("+") if n.lstrip("+").startswith("engine.thermal.") else f"engine.thermal.{n.lstrip('+')}"
             for n in names]
    bad = [p for p in paths if p not in BOUNDS]
    if bad or (not add and any(n.startswith("+") for n in names)):
        raise PhevcalError(f"--thermal-params: cannot fit {bad or spec}", channel="--thermal-params",
                           fix=f"use names from {', '.join(p.split('.')[-1] for p in BOUNDS)}, all with or all "
                               "without a leading '+'")
    return list(dict.fromkeys(PATHS + paths)) if add else paths


@handle_errors
def command(
    dataset: str = typer.Option(..., "--dataset", help="dataset NAME, NAME@VERSION or path"),
    vehicle: str = typer.Option("paper_phev", "--vehicle", help="nominal parameter set (name or TOML)"),
    groups: str = typer.Option(None, "--groups", help="comma list of manifold, vol_eff, fuel_coolant, road, fuel_map_scale, thermal, coolant_sensor (default: all the logs identify)"),
    split: str = typer.Option(None, "--split", help="e.g. 'train=nedc;validation=udds,hwfet,us06;test=wltc'"),
    name: str = typer.Option(None, "--name", help="plant to write (default <dataset>-calibrated)"),
    dt_s: float = typer.Option(1.0, "--dt-s"),
    plant: str = typer.Option(None, "--plant", help="start from this plant's physics and declared effects "
                              "instead of --vehicle (e.g. what 'phevcal diagnose' wrote): the thermal group "
                              "is simulated with the effects' fuel and heat; the plant written keeps them"),
    sensor: str = typer.Option("after", "--sensor", help="coolant sensor lag: 'after' the thermal group "
                               "(thermal parameters held) or 'joint' (fitted with them)"),
    thermal_params: str = typer.Option(None, "--thermal-params", help="comma list of engine.thermal fields the "
                                       "thermal group fits (default mass_kg, radiator_ua_kw_per_k, "
                                       "convection_ua_kw_per_k, exhaust_heat_frac); '+name' adds to the default, "
                                       "e.g. '+thermostat_open_c'"),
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
    if sensor not in ("after", "joint"):
        raise PhevcalError(f"unknown --sensor '{sensor}'", channel="--sensor", fix="use after or joint")
    effects, base_ref = [], None
    if plant:
        from phevcal.plant.artifact import plant_vehicle, read_plant
        pinfo = read_plant(plant)
        veh, effects = plant_vehicle(pinfo), list(pinfo["effects"])
        base_ref = f"{pinfo['manifest']['name']}@{pinfo['manifest']['version']}"
        log(f"physics from plant {base_ref} ({len(effects)} declared effect(s))")
    else:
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
    known = list(GROUPS) + ["thermal", "coolant_sensor"]
    if gl is not None and (not gl or any(g not in known for g in gl)):
        raise PhevcalError(f"unknown calibration group(s) {[g for g in gl if g not in known] or gl}",
                           channel="--groups", fix=f"use a comma list of {', '.join(known)}")
    chosen = gl or known
    vdict = veh.to_dict()
    static = [g for g in chosen if g not in ("thermal", "coolant_sensor")]
    # (an empty list would mean "all groups" to calibrate(): --groups thermal fits the thermal group only)
    cal = calibrate(vdict["spec"], [frames[t] for t in train], [frames[t] for t in held], groups=static,
                    engine_map=veh.engine_map, progress=log) if static else {"groups": [], "skipped": [],
                                                                            "parameters": {}}
    thermal_ok = False
    if "thermal" in chosen:
        veh_stage = VehicleParams.from_dict(apply_calibration(vdict, cal))
        th = calibrate_thermal(veh_stage, ds, train, held, frames, dt_s=dt_s, progress=log, effects=effects,
                               joint_sensor=sensor == "joint", paths=thermal_paths(thermal_params))
        if th.get("skipped"):
            cal["skipped"].append(th["skipped"])
        else:
            thermal_ok = True
            cal["groups"].append(th)
            cal["parameters"].update(th["parameters"])
    # the coolant sensor lag, after the thermal group (its parameters held), unless fitted jointly with
    # it; `--groups coolant_sensor` alone fits the lag on the thermal parameters as they stand
    if sensor == "after" and "coolant_sensor" in chosen and (thermal_ok or "thermal" not in chosen):
        veh_th = VehicleParams.from_dict(apply_calibration(vdict, cal))
        sen = calibrate_sensor(veh_th, ds, train, held, frames, dt_s=dt_s, progress=log, effects=effects)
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
    record = {"dataset": ds.ref, "dataset_hash": ds.hash, "vehicle": vehicle if not plant else None,
              "base_plant": base_ref, "sensor": sensor, "effects": [e.get("name") for e in effects],
              "train_tests": train,
              "held_out_tests": held, "dt_s": dt_s, **cal,
              "method": "scipy.optimize.least_squares (trf); std_err from s^2 (J^T J)^-1 at the optimum"}
    pname = name or f"{ds.name}-calibrated"
    with Store() as st:
        rid = st.start_run("calibrate", {"dataset": ds.ref, "vehicle": vehicle, "groups": gl, "split": split,
                                         "dt_s": dt_s, "plant": plant, "sensor": sensor}, sys.argv)
        try:
            lin = {"dataset": ds.ref, "dataset_hash": ds.hash, "calibrate_run": rid,
                   "vehicle": vehicle, "kind": "calibrated physics"}
            if plant:
                lin.update(vehicle=None, base_plant=base_ref, base_plant_hash=pinfo["manifest"].get("content_hash"))
            plant_out = save_plant(pname, applied, effects=effects, calibration=record, dt_s=dt_s, lineage=lin)
            for g in cal["groups"]:
                for when in ("before", "after"):
                    for part in ("train", "held_out"):
                        e = g[f"error_{when}"].get(part)
                        if e:
                            st.log_metric(rid, f"{g['group']}.{part}.rmse_{when}", e["rmse"])
                for p, rec in g["parameters"].items():
                    st.log_metric(rid, f"param.{p}", rec["value"])
            st.log_artifact(rid, "plant", plant_out["path"], plant_out["content_hash"])
            st.add_lineage(rid, ds.hash, ds.path, "dataset")
            st.finish_run(rid, "finished")
        except BaseException as e:
            st.finish_run(rid, "failed", error=f"{type(e).__name__}: {e}"[:2000])
            raise
    record["plant"] = {"name": plant_out["name"], "version": plant_out["version"], "path": plant_out["path"]}
    record["run_id"] = rid
    emit(record, as_json, _human)
