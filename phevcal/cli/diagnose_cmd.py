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
    db: Optional[Path] = typer.Option(None, "--db", help="Tracking store (default $PHEVCAL_DB or artifacts/phevcal.db)."),
    as_json: bool = JSON_OPT,
):
    """Trace the physics residual to missing effects and add them to the plant as declared effects."""
    from dataclasses import replace

    from phevcal.diagnose import stage
    from phevcal.diagnose.core import DiagnoseConfig
    from phevcal.diagnose.residuals import TARGETS
    from phevcal.tracking import Store

    for t in target:
        if t not in TARGETS:
            raise typer.BadParameter(f"unknown target '{t}' (use fuel, coolant or electrical)", param_hint="--target")
    if not 0 < min_gain < 1:
        raise typer.BadParameter("must be between 0 and 1, e.g. 0.03", param_hint="--min-gain")
    cfg = DiagnoseConfig()
    cfg = replace(cfg, max_effects=max_effects, targets=tuple(target) or cfg.targets,
                  search=replace(cfg.search, min_gain=min_gain, seed=seed))
    params = {"plant": plant, "dataset": dataset, "targets": list(cfg.targets), "heldout": list(heldout),
              "max_effects": max_effects, "min_gain": min_gain, "seed": seed}
    st = Store(db)
    try:
        with st.run("diagnose", params, argv=["phevcal", *sys.argv[1:]]) as run_id:
            out = stage.run(plant, dataset, cfg=cfg, heldout=list(heldout) or None, progress=log)
            info = out["plant_info"]
            st.add_lineage(run_id, info["manifest"].get("content_hash"), info["path"], "plant")
            st.add_lineage(run_id, out["dataset"]["hash"], out["dataset"]["path"], "dataset")
            res = out["result"]
            written = None
            if res["effects"]:
                written = stage.write_plant(out, run_id=run_id)
                st.log_artifact(run_id, "plant", written["path"], written["content_hash"])
            from phevcal.atomic import atomic_dir
            from phevcal.diagnose.figures import residual_figures
            from phevcal.paths import artifacts_root
            fig_dir = artifacts_root() / "reports" / "diagnose" / f"run{run_id}"
            n = 1
            while fig_dir.exists():  # another store under the same artifacts root used this id
                n += 1
                fig_dir = artifacts_root() / "reports" / "diagnose" / f"run{run_id}-{n}"
            with atomic_dir(fig_dir) as tmp:
                figs = [str(fig_dir / Path(f).name) for f in residual_figures(res["tds_before"], res["tds_after"], tmp)]
            for f in figs:
                st.log_artifact(run_id, "figure", f)
            for e in res["errors"]:
                st.log_metric(run_id, f"{e['target']}/{e['test']}/{e['stage']}/{e['model']}/mae", e["mae"])
                st.log_metric(run_id, f"{e['target']}/{e['test']}/{e['stage']}/{e['model']}/mse", e["mse"])
            st.log_metric(run_id, "effects_added", len(res["effects"]))
    finally:
        st.close()
    result = {
        "run_id": run_id,
        "plant_in": f"{info['manifest']['name']}@{info['manifest']['version']}",
        "dataset": out["dataset"]["ref"],
        "plant": None if written is None else {"name": written["name"], "version": written["version"],
                                               "path": written["path"], "reused": written["reused"]},
        "targets": out["evaluator"]["targets"],
        "fit_tests": out["evaluator"]["fit_tests"], "heldout_tests": out["evaluator"]["heldout_tests"],
        "residual": res["summaries"], "residual_after": res["residual_after"],
        "effects": [stage.effect_record(e) for e in res["effects"]],
        "errors": [{k: v for k, v in e.items() if k != "n"} for e in res["errors"]],
        "history": [{k: v for k, v in h.items() if k != "errors"} for h in res["history"]],
        "figures": figs,
        "hybrid": ("not refit: the parent's residual models are carried over unchanged and were fitted on the "
                   "parent's physics; refit them on the new physics with 'phevcal fit-residual --dataset "
                   f"{out['dataset']['ref']} --base-plant "
                   f"{(written['name'] + '@' + written['version']) if written else 'PLANT'}'"),
    }

    def human(o):
        typer.echo(f"diagnosis run {o['run_id']}: plant {o['plant_in']} on dataset {o['dataset']} "
                   f"(fit {len(o['fit_tests'])} tests, held out {o['heldout_tests']})")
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
        typer.echo(f"{'target':10s} {'test':28s} {'split':8s} {'stage':6s} {'mae':>10s} {'mse':>10s} {'mre':>8s} unit")
        for e in o["errors"]:
            typer.echo(f"{e['target']:10s} {e['test'][:28]:28s} {e['split']:8s} {e['stage']:6s} {_fmt(e['mae']):>10s} "
                       f"{_fmt(e['mse']):>10s} {_fmt(e['mre'], 3):>8s} {e['unit']}")
        for t, s in o["residual_after"].items():
            typer.echo(f"  left for a learned correction, {t}: {_fmt(s.get('energy_left_share'), 3)} of the residual "
                       f"energy, structured share {_fmt(s.get('structured_share'), 3)}")
        typer.echo(f"figures: {', '.join(o['figures'])}")
        typer.echo(f"hybrid: {o['hybrid']}")
        if o["plant"]:
            typer.echo(f"plant written: {o['plant']['name']}@{o['plant']['version']} ({o['plant']['path']})")
        else:
            typer.echo("no new plant version (nothing traced)")

    emit(result, as_json, human)
