"""CLI: phevcal diagnose --plant P --dataset D [--json]."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


def _fmt(v, p=4):
    return "-" if v is None else f"{v:.{p}g}"


@handle_errors
def command(
    plant: str = typer.Option(..., "--plant", "-p", help="Plant NAME, NAME@VERSION or path."),
    dataset: str = typer.Option(..., "--dataset", "-d", help="Dataset NAME, NAME@VERSION or path."),
    target: List[str] = typer.Option([], "--target", help="fuel | coolant | electrical (repeat; default all)."),
    heldout: List[str] = typer.Option([], "--heldout", help="Test id kept out of the fit (repeat; default "
                                                            "WLTC-like tests, else the last test)."),
    max_effects: int = typer.Option(6, "--max-effects", help="Most effects added (iterations)."),
    min_gain: float = typer.Option(0.03, "--min-gain", help="Stop when no candidate removes more than this share "
                                                            "of the remaining held-out residual."),
    seed: int = typer.Option(0, "--seed", help="Seed of the XGBoost driver model."),
    refit: str = typer.Option("same", "--refit", help="same: re-fit the plant's residual models on the diagnosed "
                                                      "physics (same family, features, hyperparameters, seed, split) "
                                                      "and report the hybrid before/after; none: carry them over."),
    split: Optional[str] = typer.Option(None, "--split", help="Split of the residual refit, as fit-residual's "
                                                              "--split (default: the one recorded by the fit run "
                                                              "that wrote the plant's models, else fit-residual's "
                                                              "default)."),
    db: Optional[Path] = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Trace the physics residual to missing effects and add them to the plant as declared effects."""
    from dataclasses import replace

    from phevcal.diagnose import stage
    from phevcal.diagnose.core import DiagnoseConfig
    from phevcal.diagnose.residuals import TARGETS
    from phevcal.errors import PhevcalError
    from phevcal.tracking import Store

    for t in target:
        if t not in TARGETS:
            raise PhevcalError(f"unknown target '{t}'", channel="--target", fix="use fuel, coolant or electrical")
    if refit not in ("same", "none"):
        raise PhevcalError(f"unknown refit mode '{refit}'", channel="--refit", fix="use same or none")
    if not 0 < min_gain < 1:
        raise PhevcalError(f"--min-gain {min_gain} is not a share", channel="--min-gain",
                           fix="pass a value between 0 and 1, e.g. 0.03")
    if max_effects < 0:
        raise PhevcalError(f"--max-effects {max_effects} is negative", channel="--max-effects",
                           fix="pass 0 (only the residual summary) or more")
    cfg = DiagnoseConfig()
    cfg = replace(cfg, max_effects=max_effects, targets=tuple(target) or cfg.targets,
                  search=replace(cfg.search, min_gain=min_gain, seed=seed))
    params = {"plant": plant, "dataset": dataset, "targets": list(cfg.targets), "heldout": list(heldout),
              "max_effects": max_effects, "min_gain": min_gain, "seed": seed, "refit": refit, "split": split}
    st = Store(db)
    try:
        with st.run("diagnose", params, argv=["phevcal", *sys.argv[1:]]) as run_id:
            out = stage.run(plant, dataset, cfg=cfg, heldout=list(heldout) or None, progress=log)
            info = out["plant_info"]
            st.add_lineage(run_id, info["manifest"].get("content_hash"), info["path"], "plant")
            st.add_lineage(run_id, out["dataset"]["hash"], out["dataset"]["path"], "dataset")
            res = out["result"]
            split_used, split_src = split, "--split"
            if split is None:
                split_used, split_src = _recorded_split(st, info)
            hyb = stage.refit_hybrid(out, mode=refit, split=split_used, split_source=split_src, progress=log)
            all_errors = res["errors"] + hyb["errors"]
            written = None
            if res["effects"]:
                written = stage.write_plant(out, run_id=run_id)
                st.log_artifact(run_id, "plant", written["path"], written["content_hash"])
            from phevcal.atomic import atomic_dir
            from phevcal.diagnose.figures import hybrid_figures, residual_figures
            from phevcal.paths import artifacts_root
            fig_dir = artifacts_root() / "reports" / "diagnose" / f"run{run_id}"
            n = 1
            while fig_dir.exists():  # another store under the same artifacts root used this id
                n += 1
                fig_dir = artifacts_root() / "reports" / "diagnose" / f"run{run_id}-{n}"
            with atomic_dir(fig_dir) as tmp:
                figs = [str(fig_dir / Path(f).name) for f in residual_figures(res["tds_before"], res["tds_after"], tmp)
                        + hybrid_figures(hyb.get("traces") or {}, tmp)]
            for f in figs:
                st.log_artifact(run_id, "figure", f)
            for e in all_errors:
                st.log_metric(run_id, f"{e['target']}/{e['test']}/{e['stage']}/{e['model']}/mae", e["mae"])
                st.log_metric(run_id, f"{e['target']}/{e['test']}/{e['stage']}/{e['model']}/mse", e["mse"])
                st.log_metric(run_id, f"{e['target']}/{e['test']}/{e['stage']}/{e['model']}/mre", e["mre"])
            st.log_metric(run_id, "effects_added", len(res["effects"]))
            for tgt, rows in hyb["residual_left"].items():
                for sp, row in rows.items():
                    for k, v in row.items():
                        if isinstance(v, (int, float)):
                            st.log_metric(run_id, f"hybrid/{tgt}/{sp}/{k}", v)
    finally:
        st.close()
    result = {
        "run_id": run_id,
        "plant_in": f"{info['manifest']['name']}@{info['manifest']['version']}",
        "dataset": out["dataset"]["ref"],
        "plant": None if written is None else {"name": written["name"], "version": written["version"],
                                               "path": written["path"], "reused": written["reused"]},
        "targets": out["evaluator"]["targets"],
        "coolant_heat": stage.coolant_heat_of(info),
        "fit_tests": out["evaluator"]["fit_tests"], "heldout_tests": out["evaluator"]["heldout_tests"],
        "residual": res["summaries"], "residual_after": res["residual_after"],
        "effects": [stage.effect_record(e) for e in res["effects"]],
        "errors": [{k: v for k, v in e.items() if k != "n"} for e in all_errors],
        "history": [{k: v for k, v in h.items() if k != "errors"} for h in res["history"]],
        "figures": figs,
        "hybrid": stage.hybrid_record(hyb),
    }

    def human(o):
        typer.echo(f"diagnosis run {o['run_id']}: plant {o['plant_in']} on dataset {o['dataset']} "
                   f"(fit {len(o['fit_tests'])} tests, held out {o['heldout_tests']})")
        if o["coolant_heat"] == "corrected_fuel":
            typer.echo("  the plant heats its coolant with its corrected fuel: the diagnosis does too (the parent "
                       "hybrid's fuel on each log), the hybrid before/after is run coupled")
        for t, s in o["residual"].items():
            drv = ", ".join(f"{d['signal']} {d['shap_share'] * 100:.0f}%" for d in s.get("driving_signals", [])[:4])
            typer.echo(f"  {t}: residual bias {_fmt(s.get('bias'))} {s.get('unit')}, rms {_fmt(s.get('rms'))}, "
                       f"lag-1 autocorr {_fmt(s.get('autocorr_lag1'), 3)}, structured share "
                       f"{_fmt(s.get('structured_share'), 3)}; drivers: {drv}")
        for t, v in o["targets"].items():
            if not v.get("available"):
                typer.echo(f"  {t}: not diagnosed ({v.get('why', 'the logs lack its channels')})")
        if not o["effects"]:
            typer.echo("no effect traced (no candidate explains enough of the held-out residual)")
        for e in o["effects"]:
            typer.echo(f"effect {e['name']} [{e['target']}]: {e['statement']}")
        typer.echo(f"{'target':10s} {'test':28s} {'split':10s} {'model':8s} {'stage':6s} {'mae':>10s} {'mse':>10s} "
                   f"{'mre':>8s} unit")
        for e in o["errors"]:
            typer.echo(f"{e['target']:10s} {e['test'][:28]:28s} {e['split']:10s} {e['model']:8s} {e['stage']:6s} "
                       f"{_fmt(e['mae']):>10s} "
                       f"{_fmt(e['mse']):>10s} {_fmt(e['mre'], 3):>8s} {e['unit']}")
        for t, s in o["residual_after"].items():
            typer.echo(f"  left for a learned correction, {t}: {_fmt(s.get('energy_left_share'), 3)} of the residual "
                       f"energy, structured share {_fmt(s.get('structured_share'), 3)}")
        typer.echo(f"figures: {', '.join(o['figures'])}")
        h = o["hybrid"]
        typer.echo(f"hybrid: {h['status']}" + (f" (split {h['split'] or 'default'} from {h['split_source']})"
                                               if h["status"] == "refit" else ""))
        for tgt, rows in (h.get("residual_left") or {}).items():
            for sp, r in rows.items():
                typer.echo(f"  {tgt} [{sp}]: residual left for the learned model {_fmt(r['residual_energy_left_share'], 3)} "
                           f"of the energy before (rms {_fmt(r['physics_residual_rms_before'])} -> "
                           f"{_fmt(r['physics_residual_rms_after'])} {r['unit']}); hybrid rms "
                           f"{_fmt(r['hybrid_rms_before'])} -> {_fmt(r['hybrid_rms_after'])} {r['unit']}")
        if o["plant"]:
            typer.echo(f"plant written: {o['plant']['name']}@{o['plant']['version']} ({o['plant']['path']})")
        else:
            typer.echo("no new plant version (nothing traced)")

    emit(result, as_json, human)


def _recorded_split(st, info) -> tuple:
    """The split the parent's residual models were fitted with: the fit run's --split, when that
    run is in this store and read the same dataset; else fit-residual's default."""
    from phevcal.errors import PhevcalError

    lin = info.get("lineage") or {}
    rid = lin.get("fit_run")
    if rid is None or not info.get("residual_specs"):
        return None, "fit-residual's default (no fit run recorded)"
    try:
        run = st.get_run(rid)
    except PhevcalError:
        return None, f"fit-residual's default (fit run {rid} is not in this store)"
    p = run.get("params") or {}
    if run.get("stage") != "fit-residual" or p.get("dataset_hash") != lin.get("dataset_hash"):
        return None, f"fit-residual's default (run {rid} of this store is not the fit that wrote the plant)"
    return p.get("split"), f"fit run {rid}"
