"""CLI: phevcal select-features -- XGBoost importance + Pearson pruning for one residual target."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log


def _human(r):
    typer.echo(f"feature selection for the {r['target']} residual on {r['dataset']} "
               f"({r['n_rows']} training rows; ranked by XGBoost '{r['importance_type']}', all three types shown)")
    typer.echo(f"{'rank':>4} {'channel':22s} {'weight':>7s} {'gain':>7s} {'cover':>7s}  status")
    for row in r["table"]:
        typer.echo(f"{row['rank']:>4} {row['channel']:22s} {row['weight']:7.3f} {row['gain']:7.3f} "
                   f"{row['cover']:7.3f}  {row['status']}")
    for d in r["dropped_correlated"]:
        typer.echo(f"  pruned {d['channel']} (|rho|={abs(d['rho']):.2f} with {d['because_of']} > {r['corr_threshold']})")
    typer.echo(f"selected: {', '.join(r['selected'])}")
    a = r["agreement"]
    typer.echo(f"paper's selection: {', '.join(r['paper'])}")
    typer.echo(f"  in both: {a['in_both']}; only ours: {a['only_ours']}; only the paper: {a['only_paper']} "
               f"(of which not produced by this plant: {a['paper_not_candidates']}); Jaccard {a['jaccard']:.2f}")
    typer.echo(f"report: {r['report_dir']}")


@handle_errors
def command(
    dataset: str = typer.Option(..., "--dataset", help="dataset NAME, NAME@VERSION or path"),
    target: str = typer.Option(..., "--target", help="coolant | fuel"),
    corr_threshold: float = typer.Option(0.9, "--corr-threshold", help="drop the less important of any pair with |rho| above this"),
    min_importance: float = typer.Option(0.02, "--min-importance", help="drop channels below this normalised importance"),
    importance_type: str = typer.Option("gain", "--importance-type", help="weight | gain | cover (ranking)"),
    seed: int = typer.Option(0, "--seed"),
    base_plant: str = typer.Option(None, "--base-plant", help="plant whose physics is replayed (default: <dataset>-calibrated if it exists, else --vehicle)"),
    vehicle: str = typer.Option("paper_phev", "--vehicle"),
    split: str = typer.Option(None, "--split", help="e.g. 'train=nedc;validation=udds,hwfet,us06;test=wltc'"),
    dt_s: float = typer.Option(1.0, "--dt-s", help="plant step the residuals are fitted at"),
    out: Path = typer.Option(None, "--out", help="report directory (default artifacts/features/<dataset>/<target>-<hash>)"),
    as_json: bool = JSON_OPT,
):
    """XGBoost + Pearson feature selection for a residual model (Fig. 8)."""
    from phevcal.atomic import atomic_dir
    from phevcal.errors import PhevcalError
    from phevcal.features import select_features
    from phevcal.features.figures import write_figures
    from phevcal.hashing import sha256_file, sha256_json
    from phevcal.ingest.dataset import load_dataset
    from phevcal.paths import artifacts_root
    from phevcal.residual.stage import base_physics, selection_frame
    from phevcal.residual.targets import parse_split, prepare
    from phevcal.tracking import Store

    if target not in ("coolant", "fuel"):
        raise PhevcalError(f"unknown target '{target}'", channel="--target", fix="use coolant or fuel")
    ds = load_dataset(dataset)
    veh, effects, base = base_physics(base_plant, vehicle, ds.name, say=log)
    prepared = prepare(ds, veh, dt_s=dt_s, split_map=parse_split(split), progress=log,
                       effects=effects)
    frame, ycol, cand = selection_frame(prepared, target, "train")
    sel = select_features(frame, ycol, [c for c in cand], target=target, corr_threshold=corr_threshold,
                          min_importance=min_importance, importance_type=importance_type, seed=seed)
    params = {"dataset": ds.ref, "dataset_hash": ds.hash, "target": target, "corr_threshold": corr_threshold,
              "min_importance": min_importance, "importance_type": importance_type, "seed": seed,
              "dt_s": dt_s, "split": split, **base, "calibration": None}
    h = sha256_json(params)[:12]
    report = Path(out) if out else artifacts_root() / "features" / f"{ds.name}@v{ds.version}" / f"{target}-{h}"
    res = {"dataset": ds.ref, **sel.to_dict(), "params": params}
    if report.exists():
        log(f"same selection already written: {report}")
    else:
        with atomic_dir(report) as tmp:
            write_figures(sel, tmp)
            (Path(tmp) / "selection.json").write_text(json.dumps(res, indent=2, default=str))
    res["report_dir"] = str(report)
    res["figures"] = sorted(str(p) for p in report.glob("*.png"))
    with Store() as st:
        rid = st.record_run("select-features", params=params, argv=sys.argv,
                            metrics={f"importance.{r['channel']}": r[importance_type] for r in sel.table},
                            artifacts=[("feature-selection", report / "selection.json",
                                        sha256_file(report / "selection.json"))],
                            lineage=[(ds.hash, ds.path, "dataset")])
    res["run_id"] = rid
    emit(res, as_json, _human)
