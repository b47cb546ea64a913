"""The diagnose stage: plant + dataset -> traced effects, before/after errors, a new plant version.

``run(plant_ref, dataset_ref, ...)`` reads the plant artifact (hashes checked by the plant room's
``read_plant``), evaluates its physics on the dataset's logs (phevcal.diagnose.physics_eval),
runs the loop (phevcal.diagnose.core) and returns plain data. ``write_plant(...)`` saves the new
version through the plant room's ``save_plant``: the parent's vehicle, calibration and residual
models, plus the declared effects it had and the ones traced here, with lineage to the parent
plant, the dataset and the diagnosis run. The stage records nothing in the tracking store: the
CLI does.
"""

from __future__ import annotations

from pathlib import Path

from phevcal.diagnose.core import DiagnoseConfig, diagnose
from phevcal.diagnose.physics_eval import build_evaluator
from phevcal.errors import PhevcalError
from phevcal.physics.declared import effects_from_list


def effect_record(e) -> dict:
    return {"target": e.meta.get("diagnosis_target"), "effect_key": e.target, "name": e.name,
            "statement": e.statement, "weak_evidence": e.meta.get("weak_evidence", []),
            "heldout_gain": e.meta.get("heldout_gain"), "param_ci": e.meta.get("param_ci", {}),
            "terms": [{"signal": t.signal, "form": t.form, "params": t.params, "coef": t.coef,
                       "ci_low": t.ci_low, "ci_high": t.ci_high, "unit": t.unit} for t in e.terms]}


def run(plant_ref: str, dataset_ref: str, *, cfg: DiagnoseConfig = DiagnoseConfig(), heldout=None,
        progress=None) -> dict:
    from phevcal.ingest.dataset import load_dataset
    from phevcal.plant.artifact import read_plant
    from phevcal.vehicles import VehicleParams

    info = read_plant(plant_ref)
    ds = load_dataset(dataset_ref)
    veh = VehicleParams.from_dict(info["vehicle"])
    dt_s = float(info["plant"].get("dt_s", 1.0))
    effects0 = effects_from_list(info["effects"])
    evaluate, ev_info = build_evaluator(veh, ds, dt_s=dt_s, targets=cfg.targets, heldout=heldout, progress=progress)
    res = diagnose(evaluate, effects0, cfg, progress=progress)
    return {"plant_info": info, "dataset": {"ref": ds.ref, "hash": ds.hash, "path": str(ds.path)},
            "evaluator": ev_info, "result": res, "effects0": effects0}


def write_plant(out: dict, *, run_id=None) -> dict:
    from phevcal.plant.artifact import save_plant
    from phevcal.residual.model import ResidualModel

    info = out["plant_info"]
    res = out["result"]
    m = info["manifest"]
    residuals = {t: ResidualModel.load(Path(info["path"]) / "residual" / t) for t in info.get("residual_specs", {})}
    metrics = dict(info.get("metrics") or {})
    metrics["diagnosis"] = {"effects": [effect_record(e) for e in res["effects"]], "errors": res["errors"],
                            "run_id": run_id,
                            "residual_models": ("carried over from the parent plant, fitted on its physics "
                                                "(without these effects): refit them" if residuals else "none")}
    lineage = {"parent_plant": f"{m['name']}@{m['version']}", "parent_content_hash": m.get("content_hash"),
               "dataset": out["dataset"]["ref"], "dataset_hash": out["dataset"]["hash"],
               "diagnosis_run": run_id, "stage": "diagnose"}
    if not res["effects"]:
        raise PhevcalError("no effect was traced: the plant is unchanged and no new version is written",
                           fix="nothing to do")
    return save_plant(m["name"], info["vehicle"], effects=list(out["effects0"]) + list(res["effects"]),
                      residuals=residuals, calibration=info.get("calibration"), metrics=metrics,
                      lineage=lineage, dt_s=float(info["plant"].get("dt_s", 1.0)))
