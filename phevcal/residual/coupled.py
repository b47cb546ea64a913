"""A hybrid plant whose coolant is heated by its corrected fuel (``fit-residual --coolant-heat``).

Why: the physics heats the coolant with the waste heat of the fuel *it* burns (m^a). Where the
fuel model is short (cold-start enrichment, friction), the coolant model is short of heat, and
the calibration hides that in a smaller thermal mass (sample data: 66 kg, truth 90 kg; README of
this room, third session). The fuel correction knows the missing fuel. In a plant fitted with
``coolant_heat = "corrected_fuel"`` the fuel correction of one step (``dm = m - m^a``, engine
running) is burnt fuel whose waste heat enters the physics' heat balance at the next step
(``PhysicsPlant.step(heat_fuel_gps=...)``, ``phevcal.plant.hybrid``); this module fits and
evaluates such a plant.

Fit (:func:`fit_heated`), after the ordinary fit of both targets (pass 1, :func:`fit_residuals`):

1. the heat fuel of every test: pass 1's free-running fuel correction, one step late;
2. the thermal group re-fitted on the training tests with that heat (``calibrate_thermal``:
   thermal mass, radiator UA, convection UA, exhaust share, thermostat opening and the coolant
   sensor lag jointly -- with the missing heat supplied the lag no longer trades off against the
   mass);
3. the tests replayed with the re-fitted physics and that heat, and both residual models fitted
   again on them (pass 2, same features, same settings);
4. every family evaluated *coupled* (:func:`hybrid_replay`: physics, coolant and fuel models
   stepped together, the fuel correction heating the next step, as the plant runs), the family of
   each target chosen on the coupled free-running validation MAE.

The physics baselines of the comparison stay those of pass 1 (the calibrated physics as it
stands), so the ratios say what the plant gains over the physics model. Validation and test
tests enter nothing but their own (plant-signal) replays.
"""

from __future__ import annotations

import numpy as np

from phevcal.residual.fit import SPLITS, _records
from phevcal.residual.windows import feature_columns

THERMAL_PATHS = ["engine.thermal.mass_kg", "engine.thermal.radiator_ua_kw_per_k",
                 "engine.thermal.convection_ua_kw_per_k", "engine.thermal.exhaust_heat_frac",
                 "engine.thermal.thermostat_open_c"]
COOLANT_HEAT = ("physics", "corrected", "auto")


def _features(row: dict, names, t_dyn: float, t_cor: float) -> np.ndarray:
    return np.array([feature_columns(row, names, t_dyn, t_cor)], dtype=np.float64)


def hybrid_replay(vehicle, test: dict, models: dict, *, dt_s: float = 1.0, effects=()) -> dict:
    """Replay one prepared test with the residual models inside, coupled through the heat.

    Returns ``{"frame": replay frame, "coolant": corrected coolant, "fuel": corrected fuel,
    "heat_fuel": the heat fuel of each step}`` (arrays per step).
    """
    from phevcal.residual.replay import replay

    cm, fm = models.get("coolant"), models.get("fuel")
    cs = cm.stepper(1) if cm is not None else None
    fs = fm.stepper(1) if fm is not None else None
    n = len(test["logged"])
    t_out, m_out, hf_out = np.zeros(n), np.zeros(n), np.zeros(n)
    hf_now = [0.0]

    def hook(k, row):
        t_dyn = float(row["coolant_dynamic_c"])
        t_cor = t_dyn + (float(cs.step(_features(row, cm.features, t_dyn, t_dyn))[0]) if cs is not None else 0.0)
        m_a, on = float(row["fuel_a_gps"]), bool(row["eng_on"])
        m_cor = m_a
        if fs is not None:
            d = float(fs.step(_features(row, fm.features, t_dyn, t_cor), np.array([on]))[0])
            m_cor = max(m_a + d, 0.0) if on else m_a
        t_out[k], m_out[k], hf_out[k] = t_cor, m_cor, hf_now[0]
        hf_now[0] = m_cor - m_a
        return hf_now[0]

    fr = replay(vehicle, test["logged"], dt_s=dt_s, start=test["start"], effects=effects, heat_fuel=hook)
    return {"frame": fr, "coolant": t_out, "fuel": m_out, "heat_fuel": hf_out}


def heat_fuel_of(res: dict, tests: list[dict]) -> dict:
    """Per test: the free-running fuel correction of a fit (its chosen fuel family), one step late."""
    fam = res["chosen"]["fuel"]
    free = res["traces"]["fuel"]["free_run"][fam]
    out = {}
    for t in tests:
        d = np.asarray(free[t["id"]], float) - t["frame"]["fuel_a_gps"].to_numpy(float)
        out[t["id"]] = np.r_[0.0, d[:-1]]
    return out


def _coupled_records(target, runs, tests, fam):
    meas_col = "coolant_meas_c" if target == "coolant" else "fuel_meas_gps"
    recs = []
    for s in SPLITS:
        ids = [t for t in tests if t["split"] == s]
        if ids:
            recs.append(_records(target, fam, "free_run", s,
                                 np.concatenate([t["frame"][meas_col].to_numpy(float) for t in ids]),
                                 np.concatenate([runs[t["id"]][target] for t in ids])))
    return recs


def fit_heated(ds, vehicle, effects, tests1: list[dict], res1: dict, fit_kwargs: dict, *, dt_s: float = 1.0,
               split_map: dict | None = None, progress=None) -> dict:
    """Pass 2 (module doc). ``tests1``/``res1``: the prepared tests and the result of pass 1;
    ``fit_kwargs``: the arguments pass 1 was fitted with (families, targets, features, ...).

    Returns a result shaped as :func:`fit_residuals`'s plus ``vehicle`` (re-fitted physics),
    ``thermal`` (the calibration record of the re-fit) and ``heat_fuel`` (pass 1's, per test).
    """
    from phevcal.calibrate.core import apply_calibration
    from phevcal.calibrate.thermal import calibrate_thermal
    from phevcal.residual.fit import fit_residuals
    from phevcal.residual.targets import prepare
    from phevcal.vehicles import VehicleParams

    say = progress or (lambda m: None)
    hf = heat_fuel_of(res1, tests1)
    frames = {t["id"]: t["logged"] for t in tests1}
    train = [t["id"] for t in tests1 if t["split"] == "train"]
    held = [t["id"] for t in tests1 if t["split"] in ("validation", "test")]
    say("re-fitting the thermal group with the corrected fuel's heat (pass 1's fuel correction)")
    th = calibrate_thermal(vehicle, ds, train, held, frames, dt_s=dt_s, progress=say, effects=effects,
                           joint_sensor=True, paths=THERMAL_PATHS, heat_fuel=hf)
    if th.get("skipped"):
        return {"skipped": th["skipped"]}
    vdict = vehicle.to_dict()
    cal = {"groups": [th], "skipped": [], "parameters": dict(th["parameters"])}
    veh2 = VehicleParams.from_dict(apply_calibration(vdict, cal))
    ids = [t["id"] for t in tests1]
    tests2 = prepare(ds, veh2, dt_s=dt_s, split_map=split_map, tests=ids, progress=say, effects=effects,
                     heat_fuel=hf)
    say("pass 2: residual models on the heated physics")
    res2 = fit_residuals(tests2, **{**fit_kwargs, "progress": say})
    targets = [t for t in ("coolant", "fuel") if t in res2["models"]]
    cache: dict = {}

    def coupled(c_fam, f_fam):
        key = (c_fam, f_fam)
        if key not in cache:
            say(f"coupled replay: coolant {c_fam}, fuel {f_fam}")
            mods = {}
            if c_fam:
                mods["coolant"] = res2["models"]["coolant"][c_fam]
            if f_fam:
                mods["fuel"] = res2["models"]["fuel"][f_fam]
            cache[key] = {t["id"]: hybrid_replay(veh2, t, mods, dt_s=dt_s, effects=effects) for t in tests2}
        return cache[key]

    def val_mae(target, runs):
        col = "coolant_meas_c" if target == "coolant" else "fuel_meas_gps"
        v = [t for t in tests2 if t["split"] == "validation"]
        return float(np.mean(np.abs(np.concatenate([runs[t["id"]][target] - t["frame"][col].to_numpy(float)
                                                    for t in v]))))

    fams = {tg: list(res2["models"][tg]) for tg in targets}
    f0 = res2["chosen"].get("fuel")
    chosen, recs, val = {}, [], {}
    if "coolant" in targets:
        val["coolant"] = {c: val_mae("coolant", coupled(c, f0)) for c in fams["coolant"]}
        chosen["coolant"] = min(val["coolant"], key=val["coolant"].get)
    c0 = chosen.get("coolant")
    if "fuel" in targets:
        val["fuel"] = {f: val_mae("fuel", coupled(c0, f)) for f in fams["fuel"]}
        chosen["fuel"] = min(val["fuel"], key=val["fuel"].get)
    traces = {}
    for tg in targets:
        # physics baselines: pass 1's (the calibrated physics as it stands); one_step rows: pass 2's
        recs += [r for r in res1["comparison"] if r["target"] == tg and r["model"] not in fams[tg]]
        recs += [r for r in res2["comparison"] if r["target"] == tg and r["model"] in fams[tg]
                 and r["mode"] == "one_step"]
        tr = dict(res2["traces"][tg])
        tr["physics"], tr["baselines"] = res1["traces"][tg]["physics"], res1["traces"][tg]["baselines"]
        tr["free_run"] = {}
        for fam in fams[tg]:
            runs = coupled(fam, f0) if tg == "coolant" else coupled(c0, fam)
            recs += _coupled_records(tg, runs, tests2, fam)
            tr["free_run"][fam] = {i: r[tg] for i, r in runs.items()}
        traces[tg] = tr
    final = coupled(chosen.get("coolant"), chosen.get("fuel"))
    return {**res2, "comparison": recs, "chosen": chosen, "traces": traces, "coupled_validation_mae": val,
            "vehicle": veh2,
            "thermal": th, "heat_fuel": hf, "final_runs": final}


def validation_mae(res: dict, target: str) -> float:
    return next(r["mae"] for r in res["comparison"] if (r["target"], r["model"], r["mode"], r["split"]) ==
                (target, res["chosen"][target], "free_run", "validation"))
