"""The diagnose stage: plant + dataset -> traced effects, before/after errors, a new plant version.

``run(plant_ref, dataset_ref, ...)`` reads the plant artifact (hashes checked by the plant room's
``read_plant``), evaluates its physics on the dataset's logs (phevcal.diagnose.physics_eval),
runs the loop (phevcal.diagnose.core) and returns plain data. ``refit_hybrid(out, ...)`` re-fits the
parent's residual models on the diagnosed physics and compares the full hybrid plant before and
after (phevcal.diagnose.hybrid). ``write_plant(...)`` saves the new version through the plant
room's ``save_plant``: the parent's vehicle and calibration, the declared effects it had and the
ones traced here, and the re-fitted residual models (or, with ``--refit none``, the parent's,
marked as carried over), with lineage to the parent plant, the dataset and the diagnosis run.
The stage records nothing in the tracking store: the CLI does.
"""

from __future__ import annotations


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
    from phevcal.plant.artifact import plant_vehicle

    info = read_plant(plant_ref)
    ds = load_dataset(dataset_ref)
    veh = plant_vehicle(info)
    dt_s = float(info["plant"].get("dt_s", 1.0))
    effects0 = effects_from_list(info["effects"])
    heat = parent_heat_fuel(info, ds, veh, dt_s, progress)
    evaluate, ev_info = build_evaluator(veh, ds, dt_s=dt_s, targets=cfg.targets, heldout=heldout, progress=progress,
                                        heat_fuel_total=heat)
    if heat is not None:
        ev_info["coolant_heat"] = ("corrected_fuel: the coolant is heated by the parent plant's corrected fuel "
                                   "(its hybrid run coupled on each log)")
    res = diagnose(evaluate, effects0, cfg, progress=progress)
    return {"plant_info": info, "dataset": {"ref": ds.ref, "hash": ds.hash, "path": str(ds.path)},
            "evaluator": ev_info, "result": res, "effects0": effects0, "ds": ds, "vehicle": veh,
            "heat_fuel_total": heat}


def coolant_heat_of(info: dict) -> str:
    return (info.get("plant") or {}).get("coolant_heat", "physics")


def parent_heat_fuel(info: dict, ds, veh, dt_s: float, progress=None) -> dict | None:
    """For a plant whose coolant is heated by its corrected fuel (``plant.coolant_heat``): per test,
    that corrected fuel, from the parent hybrid run coupled on the log (the residual room's
    ``hybrid_replay``). The diagnosis then heats the coolant with it whatever fuel effects it traces
    (the child's fuel correction shrinks by what they explain; the fuel burnt stays). None otherwise."""
    if coolant_heat_of(info) != "corrected_fuel":
        return None
    from phevcal.diagnose.hybrid import load_models
    from phevcal.residual.coupled import hybrid_replay
    from phevcal.residual.targets import stepped_log

    say = progress or (lambda m: None)
    say("[diagnose] the plant heats its coolant with its corrected fuel: running its hybrid on each log")
    models = load_models(info)
    out = {}
    for tid in ds.tests:  # the log at the plant step and its start, as targets.prepare makes them
        logged, start = stepped_log(ds, tid, dt_s, need_fuel=False)
        out[tid] = hybrid_replay(veh, {"logged": logged, "start": start}, models, dt_s=dt_s,
                                 effects=info["effects"])["fuel"]
    return out


def refit_hybrid(out: dict, *, mode: str = "same", split: str | None = None, split_source: str = "",
                 progress=None) -> dict:
    """The hybrid before/after; sets ``out["hybrid"]`` and returns it.

    ``mode``: ``same`` re-fits the parent's residual models (same family, features, history,
    hyperparameters and seed, same split by whole tests: ``split`` as fit-residual's --split) on
    the physics with the traced effects; ``none`` carries them over unchanged (no hybrid after).
    """
    from phevcal.diagnose import hybrid as hy

    if mode not in hy.REFIT_MODES:
        raise PhevcalError(f"unknown --refit '{mode}'", channel="--refit", fix="use same or none")
    info, res = out["plant_info"], out["result"]
    models = hy.load_models(info)
    h = {"mode": mode, "split": split, "split_source": split_source, "errors": [], "residual_left": {},
         "refit_models": None}
    if not models:
        h["status"] = "no residual models in the parent plant (physics only): the hybrid is the physics"
    elif not res["effects"]:
        h["status"] = "no effect traced: the physics and the residual models are unchanged"
    elif mode == "none":
        h["status"] = ("not refit (--refit none): the parent's residual models are carried over unchanged, "
                       "fitted on the parent's physics; no hybrid after is reported")
    else:
        say = progress or (lambda m: None)
        veh, ds = out["vehicle"], out["ds"]
        dt_s = float(info["plant"].get("dt_s", 1.0))
        say("[diagnose] hybrid: preparing the tests with the parent's physics")
        heat = out.get("heat_fuel_total")
        before = hy.prepare_tests(ds, veh, out["effects0"], dt_s=dt_s, split=split, heat_fuel_total=heat)
        say("[diagnose] hybrid: preparing the tests with the diagnosed physics")
        eff_after = list(out["effects0"]) + list(res["effects"])
        after = hy.prepare_tests(ds, veh, eff_after, dt_s=dt_s, split=split, heat_fuel_total=heat)
        if not after:
            raise PhevcalError(f"no test of dataset {out['dataset']['ref']} falls in a split of the residual fit "
                               f"({split or 'the default split'})", channel="--split",
                               fix="pass --split as fit-residual had it, or --refit none")
        say("[diagnose] hybrid: re-fitting the residual models on the diagnosed physics")
        cool_t = float(veh.to_dict()["spec"]["engine"]["mvm"]["coolant_target_c"])
        rf = hy.refit(after, models, coolant_target_c=cool_t, progress=progress)
        coupled = ({"vehicle": veh, "dt_s": dt_s, "effects_before": out["effects0"], "effects_after": eff_after}
                   if heat is not None else None)
        kept, h["kept"] = hy.keep_better(after, rf["models"], models, coupled=coupled)
        for tgt, k in h["kept"].items():
            if isinstance(k, dict) and k["kept"] == "parent":
                say(f"[diagnose] hybrid: the parent's {tgt} model is kept (validation MAE "
                    f"{k['validation_mae']['parent']:.4g} vs {k['validation_mae']['refit']:.4g} {k['unit']} re-fitted)")
        cmp_ = hy.compare(before, models, after, kept, coupled=coupled)
        h.update(cmp_)
        h["status"] = "refit"
        h["refit_models"] = kept
        h["fit"] = {"comparison": rf["fit"]["comparison"], "chosen": rf["fit"]["chosen"],
                    "fit_s": rf["fit"]["fit_s"], "info": rf["fit"]["info"]}
        h["settings"] = {t: {"family": o["families"][0], "history": o["history"], "n_history": o["n_history"],
                             "guard": o.get("guard"), "features": rf["settings"]["features"][t]}
                         for t, o in rf["settings"]["per_target"].items()}
        h["seed"] = rf["settings"]["seed"]
        h["tests"] = {t["id"]: t["split"] for t in after}
        lin = info.get("lineage") or {}
        if lin.get("dataset_hash") and lin.get("dataset_hash") != out["dataset"]["hash"]:
            h["note"] = (f"the parent's models were fitted on dataset {lin.get('dataset')}; they are refit on "
                         f"{out['dataset']['ref']}")
    out["hybrid"] = h
    return h


def hybrid_record(h: dict | None) -> dict | None:
    """The JSON-able part of ``out["hybrid"]`` (what --json prints and the store keeps)."""
    if h is None:
        return None
    return {k: v for k, v in h.items() if k not in ("refit_models", "errors", "traces")}


def write_plant(out: dict, *, run_id=None) -> dict:
    from phevcal.diagnose.hybrid import load_models
    from phevcal.plant.artifact import save_plant

    info = out["plant_info"]
    res = out["result"]
    m = info["manifest"]
    h = out.get("hybrid") or {}
    metrics = dict(info.get("metrics") or {})
    if h.get("refit_models"):
        residuals = dict(h["refit_models"])
        how = (f"re-fitted on the diagnosed physics by diagnosis run {run_id} (same family, features, history, "
               f"hyperparameters, seed {h.get('seed')} and split)")
        parent_kept = [t for t, k in (h.get("kept") or {}).items() if isinstance(k, dict) and k["kept"] == "parent"]
        if parent_kept:
            how += (f"; the parent's {' and '.join(parent_kept)} model kept instead (lower hybrid MAE on the "
                    f"validation tests; its re-fit's rows in the comparison are not the plant's)")
        parent_cmp = {k: metrics.pop(k) for k in ("comparison", "chosen", "fit_s", "info", "headline") if k in metrics}
        metrics.update(h["fit"])
        metrics["parent_residual_fit"] = parent_cmp
    else:
        residuals = load_models(info)
        how = ("carried over from the parent plant, fitted on its physics (without these effects): refit them"
               if residuals else "none")
    metrics["diagnosis"] = {"effects": [effect_record(e) for e in res["effects"]],
                            "errors": res["errors"] + list(h.get("errors") or []),
                            "run_id": run_id, "residual_models": how,
                            "residual_left": h.get("residual_left") or {}, "kept": h.get("kept")}
    lineage = {"parent_plant": f"{m['name']}@{m['version']}", "parent_content_hash": m.get("content_hash"),
               "dataset": out["dataset"]["ref"], "dataset_hash": out["dataset"]["hash"],
               "diagnosis_run": run_id, "stage": "diagnose",
               "residual_refit": ({"mode": h.get("mode"), "seed": h.get("seed"), "split": h.get("split"),
                                   "split_source": h.get("split_source"), "settings": h.get("settings")}
                                  if h.get("refit_models") else {"mode": h.get("mode", "none"), "carried_over": bool(residuals)})}
    if not res["effects"]:
        raise PhevcalError("no effect was traced: the plant is unchanged and no new version is written",
                           fix="nothing to do")
    return save_plant(m["name"], info["vehicle"], effects=list(out["effects0"]) + list(res["effects"]),
                      residuals=residuals, calibration=info.get("calibration"), metrics=metrics,
                      lineage=lineage, dt_s=float(info["plant"].get("dt_s", 1.0)),
                      settings={"coolant_heat": coolant_heat_of(info)})
