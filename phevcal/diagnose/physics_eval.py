"""The physics driven by the logged inputs, as an evaluator for :func:`phevcal.diagnose.core.diagnose`.

Per test (resampled to the plant step by the ingest room's box average), the physics model of
the plant's vehicle is evaluated along the *logged* operating point, and a declared effect enters
exactly where the plant adds it (docs/CONTRACTS.md, effects):

* **fuel** — model fuel rate at the logged engine speed and torque: the residual room's replay
  (``phevcal.residual.replay``, m^a of Eq. 11) when it is installed, else the quasi-static map
  m^q (``EngineMap.fuel_rate_gps``). ``fuel_rate_gps`` effects add to it while the engine runs.
  The effect-state signal ``fuel_rate_gps`` is the quasi-static m^q before effects, as the
  plant and the residual replay hand it to their effects (phevcal/physics/declared.py says why).
  With fuel or coolant-heat effects, the physics is replayed *with* them: their heat warms the
  coolant, which shifts m^d; the model fuel is then that replay's m^a (without the effects' own
  fuel) plus the effects evaluated on the diagnosis' signals -- the plant's fuel step for step
  (tests/unit/test_diagnose_effect_state.py). Leaving that heat out left a small residual that
  correlates with the temperatures, and it was traced as spurious intake-temperature terms.
* **electrical** — model battery power from the logged machine operating points
  (``MachineMap.elec_power_kw`` of MG1 and MG2) plus the vehicle's declared auxiliary load and
  the engine's start energy on the step it starts (as the plant draws it);
  measured = bat_voltage_v × bat_current_a / 1000. ``elec_load_kw`` effects add to it.
* **coolant** — the heat flow the thermal model misses needs the physics' coolant balance stepped
  from the measured temperature; the physics room's thermal model is used when it exposes it
  (``phevcal.physics.thermal``), otherwise the coolant target is reported as not available.

Signals given to the candidate library are the logged channels that the plant also produces (the
effect-state dict), derived ones (``eng_power_kw``, ``accel_mps2``, ``bat_power_kw``, ``eng_on``,
``mode`` from the shifting drums) and the event clocks of :func:`phevcal.diagnose.library.event_clocks`.
The target's own measurement is never a signal of its own residual.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from phevcal.diagnose.library import event_clocks
from phevcal.diagnose.residuals import TargetData, sensor_lag, smooth
from phevcal.errors import PhevcalError
from phevcal.physics.fuel import averaged
from phevcal.units import RADPS_PER_RPM

ENG_ON_RPM = 300.0        # engine counted as running above this speed (idle is ~800-1000 rpm)
FUEL_ON_GPS = 0.05        # without an engine-speed channel: running while fuel flows above this
HELDOUT_CYCLES = ("wltc", "wltc3b", "wltc_class3b")
SMOOTH_S = 9.0            # centred moving average of the coolant heat residual (and of every basis)


def _to_step(frame: pd.DataFrame, dt_s: float) -> pd.DataFrame:
    from phevcal.ingest.resample import resample

    cols = {c: frame[c].to_numpy(float) for c in frame.columns if frame[c].dtype.kind in "fiub"}
    out, _ = resample(cols, 1.0 / float(dt_s))
    return pd.DataFrame(out)


# The cycle a test drove: the residual room's rule, one implementation.
from phevcal.residual.targets import cycle_of  # noqa: E402,F401


def signals_of(f: pd.DataFrame, dt_s: float) -> pd.DataFrame:
    """Effect-state signals from a logged frame at the plant step."""
    n = len(f)
    out = {"time_s": f["time_s"].to_numpy(float) - float(f["time_s"].iloc[0]), "dt_s": np.full(n, dt_s)}
    v = f["veh_speed_mps"].to_numpy(float)
    out["veh_speed_mps"] = v
    out["accel_mps2"] = np.gradient(v, dt_s) if n > 1 else np.zeros(n)
    for c in ("eng_speed_rpm", "eng_torque_nm", "coolant_temp_c", "oil_temp_c", "ambient_temp_c",
              "intake_temp_c", "soc_frac", "bat_current_a"):
        if c in f.columns and np.isfinite(f[c].to_numpy(float)).all():
            out[c] = f[c].to_numpy(float)
    if "eng_speed_rpm" in out:
        on = out["eng_speed_rpm"] > ENG_ON_RPM
    elif "fuel_rate_gps" in f.columns:
        on = f["fuel_rate_gps"].to_numpy(float) > FUEL_ON_GPS
    else:
        on = np.ones(n, bool)
    out["eng_on"] = on.astype(float)
    if "eng_speed_rpm" in out and "eng_torque_nm" in out:
        out["eng_power_kw"] = out["eng_speed_rpm"] * out["eng_torque_nm"] * RADPS_PER_RPM / 1000.0
    if "bat_current_a" in out and "bat_voltage_v" in f.columns:
        out["bat_power_kw"] = f["bat_voltage_v"].to_numpy(float) * out["bat_current_a"] / 1000.0
    mode = None
    if "clutch_s1" in f.columns and "clutch_s2" in f.columns:
        mode = np.round(f["clutch_s1"].to_numpy(float)) * 2 + np.round(f["clutch_s2"].to_numpy(float))
        out["mode"] = mode
    out.update(event_clocks(out["time_s"], out["eng_on"], mode))
    return pd.DataFrame(out)


def _aux_kw(vehicle) -> float:
    for path in (("spec", "vehicle", "aux_load_kw"), ("vehicle", "aux_load_kw"), ("aux_load_kw",)):
        o = vehicle
        try:
            for p in path:
                o = o[p] if isinstance(o, dict) else getattr(o, p)
            return float(o)
        except (AttributeError, KeyError, TypeError):
            continue
    return 0.0


def _model_fuel(vehicle, logged: pd.DataFrame, sig: pd.DataFrame, dt_s: float, start: dict):
    """(model fuel m^a, how, effect-state fuel): the plant hands effects the quasi-static m^q as
    ``fuel_rate_gps`` (before effects) and reports m^a (Eq. 11) plus the effects."""
    on = sig["eng_on"].to_numpy()
    try:  # the residual room's replay of the full physics (m^a), when installed
        from phevcal.residual.replay import replay
        sim = replay(vehicle, logged, dt_s=dt_s, start=start)
        return (sim["fuel_a_gps"].to_numpy(float) * on, "physics replay m^a (Eq. 11)",
                sim["fuel_q_gps"].to_numpy(float) * on)
    except ImportError:
        pass
    em = vehicle.engine_map
    q = np.asarray(em.fuel_rate_gps(sig["eng_speed_rpm"].to_numpy(), np.maximum(sig["eng_torque_nm"].to_numpy(), 0.0)), float)
    q = np.where(on > 0, q, 0.0)
    return q, "quasi-static map m^q", q


def build_evaluator(vehicle, ds, *, dt_s: float = 1.0, targets=("fuel", "coolant", "electrical"),
                    heldout: list[str] | None = None, fuel_model=None, progress=None, heat_fuel_total=None):
    """Return ``(evaluate, info)``: ``evaluate(effects) -> {target: TargetData}`` over dataset ``ds``.

    ``fuel_model(logged, signals) -> model fuel g/s`` replaces the vehicle's fuel model (e.g. a
    conventional vehicle's road-load model on a speed-only log); ``heldout``: test ids kept out of
    the fit (default: WLTC-like tests, else the last test). ``heat_fuel_total``: ``{test id: g/s per
    step}``, the fuel whose waste heat warms the coolant in place of the model's own -- for a plant
    whose coolant is heated by its corrected fuel (``plant.coolant_heat = "corrected_fuel"``), the
    parent plant's corrected fuel (see phevcal.diagnose.stage).
    """
    say = progress or (lambda m: None)
    tests = list(ds.tests)
    if len(tests) < 3:
        raise PhevcalError(f"dataset {getattr(ds, 'ref', ds)} has {len(tests)} test(s); the diagnosis "
                           "cross-validates by whole tests", fix="give a dataset with at least three tests")
    if heldout is None:
        heldout = [t for t in tests if (cycle_of(ds, t) or "") in HELDOUT_CYCLES]
        if not heldout or len(heldout) == len(tests):
            heldout = tests[-1:]
    unknown = [t for t in heldout if t not in tests]
    if unknown:
        raise PhevcalError(f"held-out test(s) {unknown} are not in dataset {getattr(ds, 'ref', ds)}",
                           channel="--heldout", fix=f"use test ids of the dataset: {tests}")
    fit = [t for t in tests if t not in heldout]
    if len(fit) < 2:
        raise PhevcalError(f"only {len(fit)} fit test(s) left after holding out {list(heldout)}",
                           channel="--heldout", fix="hold out fewer tests (cross-validation needs two fit tests)")
    prepared, info = {}, {"targets": {}, "fit_tests": fit, "heldout_tests": list(heldout), "dt_s": dt_s}
    for tid in tests:
        logged = _to_step(ds.frame(tid), dt_s)
        sig = signals_of(logged, dt_s)
        prepared[tid] = (logged, sig)
    # which targets the logs support
    fuel_ok = all("fuel_rate_gps" in lg.columns and np.isfinite(lg["fuel_rate_gps"]).any() for lg, _ in prepared.values())
    fuel_ok = fuel_ok and (fuel_model is not None or all({"eng_speed_rpm", "eng_torque_nm"} <= set(s.columns)
                                                         for _, s in prepared.values()))
    el_need = {"bat_voltage_v", "bat_current_a", "mot_speed_rpm", "mot_torque_nm", "gen_speed_rpm", "gen_torque_nm"}
    el_ok = all(el_need <= set(lg.columns) for lg, _ in prepared.values())
    base = {}
    for tid, (logged, sig) in prepared.items():
        b = {}
        if "fuel" in targets and fuel_ok:
            if fuel_model is not None:
                mf = np.asarray(fuel_model(logged, sig), float)
                b["fuel"] = (mf, "user fuel model", mf)
            else:
                b["fuel"] = _model_fuel(vehicle, logged, sig, dt_s, _start(logged, sig))
        if "electrical" in targets and el_ok:
            p = (vehicle.mot_map.elec_power_kw(logged["mot_speed_rpm"].to_numpy(), logged["mot_torque_nm"].to_numpy())
                 + vehicle.gen_map.elec_power_kw(logged["gen_speed_rpm"].to_numpy(), logged["gen_torque_nm"].to_numpy())
                 + _aux_kw(vehicle))
            # the plant draws the engine's start energy from the battery on the step it starts
            e_start = float(getattr(getattr(vehicle, "engine", None), "start_energy_kj", 0.0) or 0.0)
            p = p + np.where(sig["t_since_engine_start_s"].to_numpy() == 0.0, e_start / dt_s, 0.0)
            b["electrical"] = (np.asarray(p, float), "machine maps + declared auxiliary load + start energy", None)
        base[tid] = b
    for t in targets:
        have = all(t in b for b in base.values())
        info["targets"][t] = {"available": have, "model": next(iter(base.values())).get(t, (None, None))[1] if have else None}
    cool_ok = ("coolant" in targets and all({"coolant_temp_c", "eng_speed_rpm", "eng_torque_nm"} <= set(lg.columns)
                                            for lg, _ in prepared.values()) and fuel_model is None)
    if "coolant" in targets:
        info["targets"]["coolant"] = ({"available": True, "model": "coolant balance Eq. 10 (physics.thermal), heat "
                                       "residual from the measured temperature (smoothed over "
                                       f"{SMOOTH_S:.0f} s), error of the free-running replay"} if cool_ok else
                                      {"available": False, "why": "needs coolant_temp_c, eng_speed_rpm and eng_torque_nm "
                                                                  "and the vehicle's thermal model"})
    if not any(v["available"] for v in info["targets"].values()):
        raise PhevcalError("the dataset's logs support none of the diagnosis targets",
                           fix="fuel needs fuel_rate_gps with eng_speed_rpm and eng_torque_nm; electrical needs "
                               "bat_voltage_v, bat_current_a and the machine speeds/torques")
    say(f"[diagnose] targets: {', '.join(k for k, v in info['targets'].items() if v['available'])}; "
        f"fit tests {fit}, held-out {heldout}")

    _cache: dict = {}

    def evaluate(effects) -> dict:
        out = {}
        cool_on = info["targets"].get("coolant", {}).get("available")
        # the physics replayed with the effects (their heat changes the temperatures, and those m^d)
        thermal = [e for e in effects if e.target in ("fuel_rate_gps", "coolant_heat_kw")]
        fuel_replay = bool(info["targets"].get("fuel", {}).get("available") and fuel_model is None and thermal)
        sims = {}
        if cool_on or fuel_replay:
            # the replay depends on the effects with heat only (an electrical load does not change it)
            key = json.dumps([e.to_dict() if hasattr(e, "to_dict") else repr(e) for e in thermal], sort_keys=True,
                             default=str)
            if _cache.get("key") != key:
                _cache.update(key=key, sims=_replays(vehicle, prepared, effects, dt_s, heat_fuel_total))
            sims = _cache["sims"]
        if cool_on:
            out["coolant"] = _coolant(vehicle, prepared, effects, dt_s, fit, heldout, sims, heat_fuel_total)
        for target in ("fuel", "electrical"):
            if not info["targets"].get(target, {}).get("available"):
                continue
            frames = {}
            key = "fuel_rate_gps" if target == "fuel" else "elec_load_kw"
            for tid, (logged, sig) in prepared.items():
                model0 = base[tid][target][0]
                g = sig.copy()
                if target == "fuel" and fuel_replay:
                    # m^a of the replay with the effects, less their direct fuel (added below, from
                    # the diagnosis' own signals): what the plant's m^a is with the effects' heat
                    sim = sims[tid]
                    model0 = np.where(sig["eng_on"].to_numpy() > 0, averaged(sim["fuel_d_gps"].to_numpy(float),
                                                                            sim["fuel_q_gps"].to_numpy(float)), 0.0)
                if target == "fuel":
                    g["fuel_rate_gps"] = base[tid][target][2]   # effect-state: m^q before effects, as the plant
                    measured = logged["fuel_rate_gps"].to_numpy(float)
                    mask = g["eng_on"].to_numpy()
                else:
                    measured = logged["bat_voltage_v"].to_numpy(float) * logged["bat_current_a"].to_numpy(float) / 1000.0
                    mask = np.ones(len(g))
                data = {c: g[c].to_numpy(float) for c in g.columns}
                add = sum((e.series(data, dt_s) for e in effects if e.target == key), np.zeros(len(g)))
                pred = model0 + add
                g["residual"] = measured - pred
                g["mask"] = mask
                g["measured"], g["predicted"] = measured, pred
                frames[tid] = g
            exclude = ("bat_current_a", "bat_power_kw") if target == "electrical" else ()
            out[target] = TargetData(target, frames, dt_s, exclude=exclude,
                                     error_unit="g/s" if target == "fuel" else "kW",
                                     fit_tests=list(fit), heldout_tests=list(heldout),
                                     model_outputs=("fuel_rate_gps",) if target == "fuel" else ())
        return out

    return evaluate, info


def _start(logged: pd.DataFrame, sig: pd.DataFrame) -> dict:
    """Start temperatures of a replay: the first logged coolant (and oil) and ambient temperature."""
    st = {"coolant_temp_c": float(logged["coolant_temp_c"].iloc[0]) if "coolant_temp_c" in logged else 20.0,
          "ambient_temp_c": float(sig["ambient_temp_c"].iloc[0]) if "ambient_temp_c" in sig else 25.0}
    if "oil_temp_c" in logged:
        st["oil_temp_c"] = float(logged["oil_temp_c"].iloc[0])
    return st


def _replays(vehicle, prepared, effects, dt_s, heat_fuel_total=None) -> dict:
    """{test: the residual room's replay of the physics with ``effects``}."""
    from phevcal.residual.replay import replay
    out = {}
    for tid, (logged, sig) in prepared.items():
        for e in effects:
            if hasattr(e, "reset"):
                e.reset()
        out[tid] = replay(vehicle, logged, dt_s=dt_s, start=_start(logged, sig), effects=list(effects),
                          heat_fuel_total=(heat_fuel_total or {}).get(tid))
    return out


def delag_sensor(measured_c, tau_s: float, dt_s: float) -> np.ndarray:
    """The coolant temperature a first-order sensor of time constant ``tau_s`` was reading.

    The exact inverse of :func:`phevcal.physics.thermal.sensor_step` (the plant's sensor):
    ``s_k = s_{k-1} + a (T_k - s_{k-1})``, ``a = 1 - exp(-dt/tau)``, so
    ``T_k = s_{k-1} + (s_k - s_{k-1}) / a``; the first sample is taken as read. ``tau_s <= 0``:
    the reading itself. It amplifies the measurement noise by about 1/a (~10 for 9 s at 1 s): the
    coolant diagnosis applies it to the smoothed reading, and only where the model's heat flows are
    evaluated (their residual is formed on the sensed rate, see ``_coolant``).
    """
    s = np.asarray(measured_c, float)
    if tau_s <= 0 or len(s) < 2:
        return s.copy()
    a = 1.0 - np.exp(-float(dt_s) / float(tau_s))
    return np.r_[s[:1], s[:-1] + (s[1:] - s[:-1]) / a]


def _coolant(vehicle, prepared, effects, dt_s, fit, heldout, sims, heat_fuel_total=None) -> TargetData:
    """Heat-flow residual of the coolant balance, and the free-running temperature error."""
    from phevcal.physics import thermal as th_mod

    th = vehicle.engine.thermal
    lhv = vehicle.engine.mvm.lhv_kj_per_g
    cap = float(th_mod.heat_capacity_kj_per_k(th))
    w = max(1, int(round(SMOOTH_S / dt_s))) | 1
    tau = float(getattr(th, "coolant_sensor_tau_s", 0.0) or 0.0)
    frames = {}
    for tid, (logged, sig) in prepared.items():
        meas = logged["coolant_temp_c"].to_numpy(float)
        sim = sims[tid]
        g = sig.copy()
        # With a coolant sensor lag (engine.thermal.coolant_sensor_tau_s > 0) the log reads the
        # coolant through it: the model's heat flows are evaluated at the coolant the reading implies
        # (de-lagged after the smoothing, delag_sensor), and compared with the *sensed* rate through
        # the same lag (TargetData.sensor_tau_s: every basis is lagged alike) -- the sensor's rate is
        # exactly the lagged heat flow, so no noise is amplified where the residual is formed.
        coolant = delag_sensor(smooth(meas, w), tau, dt_s) if tau > 0 else meas
        # the log holds the temperature at the end of each step; the step's heat flows act on
        # the temperature at its start (explicit Euler, as the plant): backward difference.
        # The heat residual is smoothed afterwards (TargetData.smooth_w), the same for every basis.
        t0 = np.r_[coolant[:1], coolant[:-1]]
        g["coolant_temp_c"] = t0
        on = g["eng_on"].to_numpy() > 0
        # the plant's waste heat comes from the fuel it burns: m^a plus the fuel effects
        # (the replay's fuel_a_gps already holds them); the effect-state fuel is before effects
        g["fuel_rate_gps"] = sim["fuel_q_gps"].to_numpy(float) * on   # effect-state fuel: m^q, as the plant
        amb = g["ambient_temp_c"].to_numpy(float) if "ambient_temp_c" in g else np.full(len(g), 25.0)
        data = {c: g[c].to_numpy(float) for c in g.columns}
        data["coolant_temp_c"] = t0
        heat_eff = sum((e.series(data, dt_s) for e in effects if e.target == "coolant_heat_kw"), np.zeros(len(g)))
        p_kw = g["eng_power_kw"].to_numpy(float)
        # (a plant heated by its corrected fuel: that fuel, see build_evaluator)
        f_heat = (heat_fuel_total or {}).get(tid)
        f_heat = sim["fuel_a_gps"].to_numpy(float) if f_heat is None else np.asarray(f_heat, float)
        q_model = cap * np.asarray(th_mod.coolant_temp_dot_c_per_s(
            th, fuel_gps=np.where(on, f_heat, 0.0), lhv_kj_per_g=lhv,
            eng_power_kw=np.where(on, p_kw, 0.0), coolant_temp_c=t0, ambient_temp_c=amb, extra_kw=heat_eff), float)
        if tau > 0:
            q_sensed = cap * np.r_[0.0, np.diff(meas)] / dt_s
            g["residual"] = smooth(q_sensed, w) - sensor_lag(smooth(q_model, w), tau, dt_s)
        else:
            q_meas = cap * (coolant - t0) / dt_s
            g["residual"] = smooth(q_meas - q_model, w)
        mask = np.ones(len(g))
        mask[0] = 0.0
        g["mask"] = mask
        g["measured"], g["predicted"] = meas, sim["coolant_dynamic_c"].to_numpy(float)
        frames[tid] = g
    return TargetData("coolant", frames, dt_s, exclude=(), error_unit="°C", fit_tests=list(fit),
                      heldout_tests=list(heldout), no_rate=("coolant_temp_c",), smooth_w=w, sensor_tau_s=tau)
