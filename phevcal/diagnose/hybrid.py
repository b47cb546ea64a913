"""The hybrid plant before and after a diagnosis: residual models re-fitted on the new physics.

A diagnosis changes the physics (new declared effects), so the residual models of the parent
plant -- fitted on the residual of the *old* physics -- no longer correct the right thing. Here:

* :func:`refit_settings` reads, from the parent plant's models, what to refit: per target the
  family, features, history length, residual-history variant and hyperparameters (seed included)
  of the model the parent carries (the one ``fit-residual`` chose);
* :func:`refit` prepares the dataset's tests with the *new* physics (the residual room's
  ``targets.prepare`` with the parent's effects plus the traced ones), with the same split by whole
  tests, and re-fits exactly those models through the residual room's ``fit_residuals``
  (``per_target``: one family per target, as it was; coolant first, fuel on the corrected coolant);
* :func:`hybrid_predictions` runs a set of residual models free over prepared tests as the
  HybridPlant does (coolant ``T^cd + dT``; fuel ``max(m^a + dm, 0)`` while the engine runs, with
  the corrected coolant among its inputs);
* :func:`compare` gives the per-target, per-test MAE / MSE / MRE of the full hybrid before (old
  physics + old models) and after (new physics + re-fitted models), and how much of the residual
  is left for the learned model (residual energy of the new physics over that of the old).

Nothing is recorded here (no tracking): the CLI records what this returns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phevcal.diagnose.residuals import error_metrics
from phevcal.errors import PhevcalError

UNITS = {"coolant": "°C", "fuel": "g/s"}
MEAS = {"coolant": "coolant_meas_c", "fuel": "fuel_meas_gps"}
PHYS = {"coolant": "coolant_dynamic_c", "fuel": "fuel_a_gps"}
REFIT_MODES = ("same", "none")


def load_models(info: dict) -> dict:
    """The parent plant's residual models ({target: ResidualModel})."""
    from phevcal.residual.model import ResidualModel
    return {t: ResidualModel.load(Path(info["path"]) / "residual" / t) for t in info.get("residual_specs", {})}


def refit_settings(models: dict) -> dict:
    """What ``fit_residuals`` needs to refit each model as it was: features, per_target, seed."""
    if not models:
        raise PhevcalError("the plant has no residual models to refit", fix="use --refit none")
    per, feats, seeds = {}, {}, set()
    for t, rm in models.items():
        params = dict(rm.estimator.get_params())
        seeds.add(int(params.pop("seed", 0)))
        fam = rm.estimator.family
        per[t] = {"families": [fam], "history": "on" if rm.use_history else "off", "n_history": rm.n_history,
                  "hyper": {fam: params}}
        if hasattr(rm, "guard"):  # the residual room's domain guard, as the parent had it
            per[t]["guard"] = "on" if rm.guard else "off"
        feats[t] = list(rm.features)
    if len(seeds) > 1:
        raise PhevcalError(f"the plant's residual models were fitted with different seeds {sorted(seeds)}",
                           fix="refit them with 'phevcal fit-residual' (one seed), or use --refit none")
    return {"per_target": per, "features": feats, "seed": seeds.pop(), "targets": [t for t in ("coolant", "fuel")
                                                                                  if t in models]}


def _effect_dicts(effects) -> list[dict]:
    from phevcal.physics.declared import effects_to_list
    return effects_to_list(effects) if effects and not isinstance(next(iter(effects)), dict) else list(effects)


def prepare_tests(ds, veh, effects, *, dt_s: float, split: str | None, progress=None,
                  heat_fuel_total=None) -> list[dict]:
    """The dataset's tests with a split, prepared with ``effects`` (residual room's ``prepare``;
    ``heat_fuel_total``: the fuel that heats the coolant, for a plant heated by its corrected fuel)."""
    from phevcal.residual.targets import parse_split, prepare

    eff = _effect_dicts(effects)
    return [t for t in prepare(ds, veh, dt_s=dt_s, split_map=parse_split(split), effects=eff, progress=progress,
                               heat_fuel_total=heat_fuel_total) if t["split"]]


def refit(prepared: list[dict], models: dict, *, coolant_target_c: float, progress=None) -> dict:
    """Re-fit the parent's models on ``prepared`` (the new physics): ``{models, fit, settings}``."""
    from phevcal.residual.fit import fit_residuals

    s = refit_settings(models)
    fams = sorted({f for o in s["per_target"].values() for f in o["families"]})
    res = fit_residuals(prepared, families=fams, targets=s["targets"], features=s["features"],
                        seed=s["seed"], coolant_target_c=coolant_target_c, progress=progress,
                        per_target=s["per_target"],
                        n_history=next(iter(s["per_target"].values()))["n_history"])
    new = {t: res["models"][t][res["chosen"][t]] for t in s["targets"]}
    return {"models": new, "fit": res, "settings": s}


def _X(frame, features, coolant_corr):
    return np.stack([np.asarray(coolant_corr, float) if f == "coolant_temp_c" else frame[f].to_numpy(float)
                     for f in features], axis=1)


def hybrid_predictions(prepared: list[dict], models: dict) -> dict:
    """{test id: {"coolant": T (°C), "fuel": m (g/s)}} of physics + free-running residual models."""
    ids = [t["id"] for t in prepared]
    fr = {t["id"]: t["frame"] for t in prepared}
    cool = {i: fr[i]["coolant_dynamic_c"].to_numpy(float) for i in ids}
    if "coolant" in models:
        m = models["coolant"]
        for i, d in zip(ids, m.free_run_many([_X(fr[i], m.features, cool[i]) for i in ids])):
            cool[i] = cool[i] + d
    fuel = {i: fr[i]["fuel_a_gps"].to_numpy(float) for i in ids}
    if "fuel" in models:
        m = models["fuel"]
        gates = [fr[i]["eng_on"].to_numpy(bool) for i in ids]
        for i, g, d in zip(ids, gates, m.free_run_many([_X(fr[i], m.features, cool[i]) for i in ids], gates)):
            fuel[i] = np.where(g, np.maximum(fuel[i] + d, 0.0), fuel[i])
    return {i: {"coolant": cool[i], "fuel": fuel[i]} for i in ids}


def _split_name(s: str) -> str:
    return "held_out" if s == "test" else s


def coupled_predictions(prepared: list[dict], models: dict, vehicle, effects, dt_s: float) -> dict:
    """As :func:`hybrid_predictions` for a plant whose coolant is heated by its corrected fuel: the
    physics and the models stepped together (the residual room's ``hybrid_replay``, as the plant)."""
    from phevcal.residual.coupled import hybrid_replay

    eff = _effect_dicts(effects)
    out = {}
    for t in prepared:
        r = hybrid_replay(vehicle, t, models, dt_s=dt_s, effects=eff)
        out[t["id"]] = {"coolant": r["coolant"], "fuel": r["fuel"]}
    return out


def _predict(prepared, models, coupled, effects_key):
    if coupled:
        return coupled_predictions(prepared, models, coupled["vehicle"], coupled[effects_key], coupled["dt_s"])
    return hybrid_predictions(prepared, models)


def keep_better(after: list[dict], refit_models: dict, parent_models: dict, coupled: dict | None = None) -> tuple:
    """Per target, the re-fitted model or the parent's, whichever gives the lower hybrid MAE on the
    validation tests of ``after`` (the diagnosed physics): coolant first (with the re-fitted fuel
    model), then fuel (with the coolant model kept). A re-fit of the same family and seed can be
    worse than the model it replaces -- a recurrent coolant model fitted open loop can drift in the
    coupled plant (demo sample: 0.24 -> 0.54 degC on validation) -- and the test split decides
    nothing. Returns ``(models, record)``."""
    val = [t for t in after if t["split"] == "validation"]
    models = dict(refit_models)
    rec = {}
    if not val:
        return models, {"note": "no validation tests: the re-fitted models are kept"}
    for tgt in ("coolant", "fuel"):
        if tgt not in refit_models or tgt not in parent_models:
            continue
        maes = {}
        for who, m in (("refit", refit_models[tgt]), ("parent", parent_models[tgt])):
            pred = _predict(val, {**models, tgt: m}, coupled, "effects_after")
            maes[who] = float(np.mean(np.abs(np.concatenate(
                [pred[t["id"]][tgt] - t["frame"][MEAS[tgt]].to_numpy(float) for t in val]))))
        keep = "refit" if maes["refit"] <= maes["parent"] else "parent"
        models[tgt] = refit_models[tgt] if keep == "refit" else parent_models[tgt]
        rec[tgt] = {"kept": keep, "validation_mae": maes, "unit": UNITS[tgt]}
    return models, rec


def compare(before: list[dict], models_before: dict, after: list[dict], models_after: dict,
            coupled: dict | None = None) -> dict:
    """Hybrid errors before/after per target and test, and what is left for the learned model.

    ``coupled``: ``{"vehicle", "dt_s", "effects_before", "effects_after"}`` for a plant whose coolant
    is heated by its corrected fuel: both hybrids are then run coupled (:func:`coupled_predictions`)."""
    pb = _predict(before, models_before, coupled, "effects_before")
    pa = _predict(after, models_after, coupled, "effects_after")
    fb = {t["id"]: t for t in before}
    errors, left, traces = [], {}, {}
    targets = [t for t in ("coolant", "fuel") if t in models_before or t in models_after]
    for tgt in targets:
        energy = {"before": {}, "after": {}}
        for t in after:
            tid = t["id"]
            for stage, prep, pred in (("before", fb[tid], pb[tid]), ("after", t, pa[tid])):
                meas = prep["frame"][MEAS[tgt]].to_numpy(float)
                m = error_metrics(meas, pred[tgt])
                errors.append({"target": tgt, "test": tid, "split": _split_name(t["split"]), "stage": stage,
                               "model": "hybrid", "unit": UNITS[tgt], **{k: m[k] for k in ("mae", "mse", "mre")}})
                r = meas - prep["frame"][PHYS[tgt]].to_numpy(float)
                if tgt == "fuel":
                    r = r[prep["frame"]["eng_on"].to_numpy(bool)]
                e = pred[tgt] - meas
                if tgt == "fuel":
                    e = e[prep["frame"]["eng_on"].to_numpy(bool)]
                sp = _split_name(t["split"])
                if sp == "held_out":
                    tr = traces.setdefault(tgt, {}).setdefault(tid, {"time_s": prep["frame"].get("time_s", None)})
                    tr["measured"], tr[stage] = meas, pred[tgt]
                    tr["physics_" + stage] = prep["frame"][PHYS[tgt]].to_numpy(float)
                acc = energy[stage].setdefault(sp, [0.0, 0.0, 0])
                acc[0] += float(np.nansum(r ** 2))
                acc[1] += float(np.nansum(e ** 2))
                acc[2] += int(np.isfinite(r).sum())
        rows = {}
        for sp in sorted(set(energy["before"]) | set(energy["after"])):
            b, a = energy["before"].get(sp), energy["after"].get(sp)
            if not b or not a or b[0] <= 0:
                continue
            rows[sp] = {
                # the residual the learned model has to learn: rms of measured − physics
                "physics_residual_rms_before": float(np.sqrt(b[0] / max(b[2], 1))),
                "physics_residual_rms_after": float(np.sqrt(a[0] / max(a[2], 1))),
                "residual_energy_left_share": a[0] / b[0],
                # what the learned model then leaves: rms of measured − hybrid
                "hybrid_rms_before": float(np.sqrt(b[1] / max(b[2], 1))),
                "hybrid_rms_after": float(np.sqrt(a[1] / max(a[2], 1))),
                "learned_share_before": 1.0 - b[1] / b[0],
                "learned_share_after": (1.0 - a[1] / a[0]) if a[0] > 0 else None,
                "unit": UNITS[tgt]}
        left[tgt] = rows
    return {"errors": errors, "residual_left": left, "traces": traces}
