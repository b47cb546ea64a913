"""CLI: phevcal fit-residual -- the residual model zoo, the Table 2 comparison, a hybrid plant."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


def _print_table(res):
    cmp_ = res["comparison"]
    for target in ("coolant", "fuel"):
        recs = [r for r in cmp_ if r["target"] == target and r["split"] == "test"]
        if not recs:
            continue
        unit = recs[0]["unit"]
        typer.echo(f"\nTable 2 ({target}, test split; MAE/MSE in {unit}, MRE = sum|err|/sum|measured|)")
        typer.echo(f"{'model':14s} {'mode':9s} {'MAE':>9s} {'MSE':>10s} {'MRE':>7s}")
        for mode in ("one_step", "free_run"):
            for r in recs:
                if r["mode"] == mode and (mode == "one_step" or r["model"] not in ("dynamic", "quasi_static", "average")):
                    typer.echo(f"{r['model']:14s} {mode:9s} {r['mae']:9.4f} {r['mse']:10.5f} {r['mre']:7.4f}")
        typer.echo(f"chosen for the plant (lowest free-running validation MAE): {res['chosen'].get(target)}")
        for fam, inf in (res.get("info", {}).get(target) or {}).items():
            extra = ""
            if inf.get("n_train_samples") is not None:
                sub = "subsample" if inf["n_train_samples"] < inf["n_available_samples"] else "all of them"
                extra = f", trained on {inf['n_train_samples']} of {inf['n_available_samples']} windows ({sub})"
            typer.echo(f"  {fam}: residual history {'on' if inf.get('use_history') else 'off'}"
                       f", domain guard {'on' if inf.get('guard') else 'off'}"
                       f"{', streaming' if inf.get('streaming') else ''}, {inf.get('n_epochs') or '-'} epochs, "
                       f"fit {inf.get('fit_s', 0):.1f} s{extra}")
    ch = res.get("coolant_heat") or {}
    if ch.get("validation_coolant_mae"):
        v = ch["validation_coolant_mae"]
        typer.echo(f"\ncoolant heat ({ch['mode']}): {ch['used']} -- free-running validation coolant MAE "
                   f"{v['corrected']:.3f} degC heated by the corrected fuel, {v['physics']:.3f} by the physics' own")
    for k, v in res.get("headline", {}).items():
        typer.echo(f"{k}: {v}")
    p = res["plant"]
    typer.echo(f"\nwrote plant {p['name']}@{p['version']}  ({p['path']})")


@handle_errors
def command(
    dataset: str = typer.Option(..., "--dataset", help="dataset NAME, NAME@VERSION or path"),
    model: str = typer.Option("lstm", "--model", help="svm | mlp | rnn | lstm | all"),
    target: str = typer.Option("both", "--target", help="coolant | fuel | both"),
    name: str = typer.Option("hybrid", "--name", help="name of the plant to write"),
    n_history: int = typer.Option(10, "--n-history", "-M", help="residual history length M (steps)"),
    seed: int = typer.Option(0, "--seed"),
    base_plant: str = typer.Option(None, "--base-plant", help="plant whose physics is corrected (default <dataset>-calibrated if it exists)"),
    vehicle: str = typer.Option("paper_phev", "--vehicle"),
    split: str = typer.Option(None, "--split", help="e.g. 'train=nedc;validation=udds,hwfet,us06;test=wltc'"),
    features: str = typer.Option("select", "--features", help="select (XGBoost+Pearson on the training tests) | paper | 'coolant=a,b;fuel=c,d' | 'coolant=@REPORT_DIR;fuel=@REPORT_DIR' (select-features reports)"),
    corr_threshold: float = typer.Option(0.9, "--corr-threshold"),
    max_epochs: int = typer.Option(None, "--max-epochs", help="cap on epochs of the networks"),
    svr_max_samples: int = typer.Option(None, "--svr-max-samples", help="SVR training windows (subsample)"),
    history: str = typer.Option("auto", "--history", help="residual history as input: auto (chosen on validation) | on | off"),
    guard: str = typer.Option("auto", "--guard", help="domain guard: correction only within the training inputs' range: auto (chosen on validation) | on | off"),
    coolant_heat: str = typer.Option("auto", "--coolant-heat", help="what heats the physics coolant: physics (its own fuel) | corrected (the corrected fuel: thermal re-fitted, models fitted and evaluated coupled) | auto (the one with the lower free-running validation coolant MAE)"),
    recurrent: str = typer.Option("stream", "--recurrent", help="rnn/lstm: stream (stateful, 1 step per plant step) | window (Eq. 15 window of M)"),
    dt_s: float = typer.Option(1.0, "--dt-s", help="plant step the residuals are fitted at"),
    fig_dir: Path = typer.Option(None, "--fig-dir", help="where Fig. 13-15 go (default artifacts/reports/fit-residual/<plant>-<version>)"),
    as_json: bool = JSON_OPT,
):
    """Fit residual models (svm|mlp|rnn|lstm) and write a hybrid plant."""
    import torch

    from phevcal.errors import PhevcalError
    from phevcal.features import PAPER_SELECTION, select_features
    from phevcal.hashing import sha256_file
    from phevcal.ingest.dataset import load_dataset
    from phevcal.paths import artifacts_root
    from phevcal.plant import save_plant
    from phevcal.residual.estimators import FAMILIES
    from phevcal.residual.figures import write_figures
    from phevcal.residual.coupled import COOLANT_HEAT, fit_heated, validation_mae
    from phevcal.residual.fit import fit_residuals
    from phevcal.residual.stage import base_physics, candidates, selection_frame
    from phevcal.residual.targets import parse_split, prepare
    from phevcal.tracking import Store

    torch.set_num_threads(1)
    fams = list(FAMILIES) if model == "all" else [m.strip() for m in model.split(",")]
    bad = [m for m in fams if m not in FAMILIES]
    if bad:
        raise PhevcalError(f"unknown model '{bad[0]}'", channel="--model",
                           fix=f"use one of {', '.join(FAMILIES)} or all")
    targets = {"both": ["coolant", "fuel"], "coolant": ["coolant"], "fuel": ["fuel"]}.get(target)
    if targets is None:
        raise PhevcalError(f"unknown target '{target}'", channel="--target", fix="use coolant, fuel or both")
    if coolant_heat not in COOLANT_HEAT:
        raise PhevcalError(f"unknown --coolant-heat '{coolant_heat}'", channel="--coolant-heat",
                           fix="use physics, corrected or auto")
    if coolant_heat == "corrected" and targets != ["coolant", "fuel"]:
        raise PhevcalError("--coolant-heat corrected needs both residual models", channel="--coolant-heat",
                           fix="use --target both, or --coolant-heat physics")
    t_start = time.perf_counter()
    ds = load_dataset(dataset)
    veh, effects, base = base_physics(base_plant, vehicle, ds.name, say=log)
    prepared = [t for t in prepare(ds, veh, dt_s=dt_s, split_map=parse_split(split), progress=log,
                                   effects=effects) if t["split"]]
    # features: selected on the training tests (recorded), the paper's, or given
    feats, sel_info = {}, {}
    for tgt in targets:
        cand = candidates(prepared, tgt)
        if features == "select":
            fr, ycol, cand = selection_frame(prepared, tgt, "train")
            sel = select_features(fr, ycol, cand, target=tgt, corr_threshold=corr_threshold, seed=seed)
            feats[tgt] = sel.selected
            sel_info[tgt] = {"selected": sel.selected, "agreement": sel.agreement,
                             "table": sel.table, "importance_type": sel.importance_type}
        elif features == "paper":
            feats[tgt] = list(PAPER_SELECTION[tgt])
        else:
            given = dict(p.split("=", 1) for p in features.split(";") if "=" in p)
            if tgt not in given:
                raise PhevcalError(f"--features gives no list for '{tgt}'", channel="--features",
                                   fix="write e.g. 'coolant=eng_speed_rpm,coolant_dynamic_c;fuel=cyl_air_gps'")
            val = given[tgt]
            if val.startswith("@"):  # a report written by 'phevcal select-features'
                rep = Path(val[1:])
                rep = rep / "selection.json" if rep.is_dir() else rep
                if not rep.is_file():
                    raise PhevcalError("feature-selection report not found", file=rep, channel="--features",
                                       fix="pass the report directory or selection.json of 'phevcal select-features'")
                import json as _json
                d = _json.loads(rep.read_text())
                if d.get("target") != tgt:
                    raise PhevcalError(f"the report is for the {d.get('target')} residual, not {tgt}", file=rep,
                                       channel="--features", fix="pass the report of the right target")
                feats[tgt] = list(d["selected"])
                sel_info[tgt] = {"report": str(rep), "selected": d["selected"], "agreement": d.get("agreement")}
            else:
                feats[tgt] = [c for c in val.split(",") if c]
        if not feats[tgt]:
            raise PhevcalError(f"no features left for the {tgt} model", channel="--features",
                               fix="lower --corr-threshold or pass --features")
        if "fuel" not in targets and tgt == "fuel":
            pass
        log(f"{tgt} features: {feats[tgt]}")
    if recurrent not in ("stream", "window"):
        raise PhevcalError(f"unknown --recurrent '{recurrent}'", channel="--recurrent", fix="use stream or window")
    hyper = {}
    for f in fams:
        h = {"stream": recurrent == "stream"} if f in ("rnn", "lstm") else {}
        if max_epochs is not None and f != "svm":
            h["max_epochs"] = int(max_epochs)
        if svr_max_samples is not None and f == "svm":
            h["max_samples"] = int(svr_max_samples)
        hyper[f] = h
    cool_target = float(veh.to_dict()["spec"]["engine"]["mvm"]["coolant_target_c"])
    fit_kw = dict(families=fams, targets=targets, features=feats, n_history=n_history, seed=seed, hyper=hyper,
                  coolant_target_c=cool_target, history=history, guard=guard)
    res = fit_residuals(prepared, progress=log, **fit_kw)
    heat = {"mode": coolant_heat, "used": "physics"}
    if coolant_heat != "physics" and targets == ["coolant", "fuel"]:
        res2 = fit_heated(ds, veh, effects, prepared, res, fit_kw, dt_s=dt_s, split_map=parse_split(split),
                          progress=log)
        if res2.get("skipped"):
            heat["skipped"] = res2["skipped"]
        else:
            v1, v2 = validation_mae(res, "coolant"), validation_mae(res2, "coolant")
            heat.update(validation_coolant_mae={"physics": v1, "corrected": v2},
                        validation_fuel_mae={"physics": validation_mae(res, "fuel"),
                                             "corrected": validation_mae(res2, "fuel")},
                        coupled_validation_mae_by_family=res2["coupled_validation_mae"], thermal=res2["thermal"])
            log(f"coolant heated by the corrected fuel: free-running validation coolant MAE {v2:.3f} vs "
                f"{v1:.3f} degC with the physics' own fuel")
            if coolant_heat == "corrected" or v2 < v1:
                heat["used"] = "corrected"
                res, veh = res2, res2["vehicle"]
    heat_rec = {k: v for k, v in heat.items() if k != "thermal"}
    if heat.get("thermal"):
        heat_rec["thermal_parameters"] = {k: v.get("value") for k, v in heat["thermal"]["parameters"].items()}
    # ---- headline figures
    def get(tg, m, mode="free_run", sp="test"):
        return next((r for r in res["comparison"] if (r["target"], r["model"], r["mode"], r["split"]) ==
                     (tg, m, mode, sp)), None)
    headline = {}
    for tg in targets:
        ref_model = "average" if tg == "fuel" else "dynamic"
        best = res["chosen"][tg]
        b, c = get(tg, ref_model), get(tg, best)
        if b and c and b["mae"]:
            headline[f"{tg}_free_run_test_mae_ratio_{best}_vs_{ref_model}"] = round(c["mae"] / b["mae"], 4)
        ranking = sorted(fams, key=lambda m: get(tg, m)["mae"] if get(tg, m) else float("inf"))
        headline[f"{tg}_ranking_free_run_test"] = ranking
    # ---- record + write plant
    with Store() as st:
        params = {"dataset": ds.ref, "dataset_hash": ds.hash, "model": fams, "target": targets,
                  "n_history": n_history, "seed": seed, "features": feats, "hyper": res["hyper"],
                  "dt_s": dt_s, "split": split, "feature_mode": features, "history": history, "guard": guard,
                  "recurrent": recurrent, "coolant_heat": coolant_heat, **{k: v for k, v in base.items()
                                                                             if k != "calibration"}}
        rid = st.start_run("fit-residual", params, sys.argv)
        try:
            chosen_models = {tg: res["models"][tg][res["chosen"][tg]] for tg in targets}
            metrics = {"comparison": res["comparison"], "chosen": res["chosen"], "fit_s": res["fit_s"],
                       "info": res["info"], "headline": headline, "coolant_heat": heat_rec}
            lineage = {"dataset": ds.ref, "dataset_hash": ds.hash, "fit_run": rid,
                       "feature_selection": {"mode": features, "corr_threshold": corr_threshold,
                                             "run": rid if features == "select" else None, "selected": feats,
                                             "reports": {t: v.get("report") for t, v in sel_info.items()
                                                         if v.get("report")}},
                       "seed": seed, **{k: v for k, v in base.items() if k != "calibration"}}
            vdict = veh.to_dict()
            calib = base.get("calibration")
            if heat["used"] == "corrected":  # the thermal re-fit is part of this plant's physics
                calib = {**(calib or {}), "coolant_heat_refit": heat["thermal"]}
            plant = save_plant(name, vdict, effects=effects, residuals=chosen_models, calibration=calib,
                               metrics=metrics, lineage=lineage, dt_s=dt_s,
                               settings={"coolant_heat": "corrected_fuel" if heat["used"] == "corrected"
                                         else "physics"})
            figs = write_figures(res, Path(fig_dir) if fig_dir else
                                 artifacts_root() / "reports" / "fit-residual" / f"{name}-{plant['version']}-run{rid}")
            for r in res["comparison"]:
                st.log_metric(rid, f"{r['target']}.{r['model']}.{r['mode']}.{r['split']}.mae", r["mae"])
            for k, v in headline.items():
                if isinstance(v, (int, float)):
                    st.log_metric(rid, k, v)
            for tg, d in res["fit_s"].items():
                for f, s in d.items():
                    st.log_metric(rid, f"fit_s.{tg}.{f}", s)
            st.log_artifact(rid, "plant", plant["path"], plant["content_hash"])
            for fpath in figs:
                st.log_artifact(rid, "figure", fpath, sha256_file(fpath))
            st.add_lineage(rid, ds.hash, ds.path, "dataset")
            if base.get("base_plant_hash"):
                st.add_lineage(rid, base["base_plant_hash"], None, "plant")
            st.finish_run(rid, "finished")
        except BaseException as e:
            st.finish_run(rid, "failed", error=f"{type(e).__name__}: {e}"[:2000])
            raise
    out = {"comparison": res["comparison"], "plant": {"name": plant["name"], "version": plant["version"],
                                                      "path": plant["path"]},
           "chosen": res["chosen"], "features": feats, "feature_selection": sel_info, "headline": headline,
           "fit_s": res["fit_s"], "info": res["info"], "coolant_heat": heat_rec, "seed": seed, "n_history": n_history, "run_id": rid,
           "figures": [str(p) for p in figs], "elapsed_s": round(time.perf_counter() - t_start, 2)}
    emit(out, as_json, _print_table)
