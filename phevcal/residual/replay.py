"""Drive the physics with a log's own engine operating point (the "same control inputs" of Fig. 7).

Adapter in the residual room (the physics room offers the components, not a replay): each step
takes the logged engine speed and brake torque (and the logged ambient temperature) and runs the
physics components exactly as the plant composes them -- the quasi-static map (m^q), the
mean-value model of Eq. (2)-(9) (``phevcal.physics.engine_mvm.mvm_step``: manifold, EGR, throttle,
lambda, m^d), Eq. (11) (m^a), and the thermal states of Eq. (10) (coolant T^cd, oil, exhaust and
EGR temperatures) integrated from the test's start temperatures. Declared effects of the base
plant are evaluated with the effect-state dict of docs/CONTRACTS.md and added where the contract
says (fuel while running, coolant heat).

The output columns are named as the plant names its output channels, with the physics coolant
temperature as the coolant sensor reads it (``engine.thermal.coolant_sensor_tau_s``, 0 = the coolant
itself) as ``coolant_dynamic_c`` (the residual target is measured minus this) and the coolant state
itself as ``coolant_model_c``; ``q_net_kw`` is the net heat flow into the coolant (as the plant).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

ENG_ON_RPM = 400.0  # a logged engine speed above this is a running engine


def replay(vehicle, frame: pd.DataFrame, *, dt_s: float = 1.0, start: dict | None = None,
           effects=(), params_override=None, heat_fuel=None, heat_fuel_total=None) -> pd.DataFrame:
    """``heat_fuel``: fuel burnt beyond the model's that heats the engine but is not reported (the
    fuel correction of a hybrid plant whose coolant is heated by its corrected fuel, see
    ``phevcal.plant.hybrid``): an array of g/s per step, or a callable ``hook(k, row) -> g/s`` called
    after step k with that step's output channels (a dict) and returning the heat fuel of step k+1
    (the plant's one-step delay). Counted only while the engine runs. ``heat_fuel_total``: instead,
    the fuel (g/s per step) whose waste heat enters in place of the model's own -- a given
    corrected-fuel trace (``phevcal diagnose`` on such a plant)."""
    from phevcal.physics import engine_mvm as mv
    from phevcal.physics import thermal as th_mod
    from phevcal.physics.declared import effects_from_list
    from phevcal.physics.fuel import averaged

    start = start or {}
    eng = vehicle.engine
    mvm, th = eng.mvm, eng.thermal
    emap = vehicle.engine_map
    n = len(frame)
    spd = np.nan_to_num(frame["eng_speed_rpm"].to_numpy(float))
    tq = np.nan_to_num(frame["eng_torque_nm"].to_numpy(float))
    amb_col = frame["ambient_temp_c"].to_numpy(float) if "ambient_temp_c" in frame else None
    amb0 = float(start.get("ambient_temp_c", 25.0))
    amb = np.where(np.isfinite(amb_col), amb_col, amb0) if amb_col is not None else np.full(n, amb0)
    on = spd > ENG_ON_RPM

    def col(name, default=0.0):
        return np.nan_to_num(frame[name].to_numpy(float), nan=default) if name in frame else np.full(n, default)

    vspd, soc, cur = col("veh_speed_mps"), col("soc_frac", 0.5), col("bat_current_a")
    pbat = col("bat_voltage_v") * cur / 1000.0
    tt = col("time_s")
    acc = np.gradient(vspd, tt) if n > 1 and np.all(np.diff(tt) > 0) else np.zeros(n)
    m_q = np.where(on, emap.fuel_rate_gps(spd, tq), 0.0)
    tmax = emap.max_torque_nm(spd)
    p_kw = tq * spd * (math.pi / 30.0) / 1000.0
    eff = effects_from_list(effects) if effects and isinstance(next(iter(effects)), dict) else list(effects)
    for e in eff:
        if hasattr(e, "reset"):
            e.reset()
    t_c = float(start.get("coolant_temp_c", 20.0))
    t_oil = float(start.get("oil_temp_c", t_c))
    t_exh = float(amb[0])  # the plant's reset: exhaust at ambient
    p_prev = mvm.ambient_press_kpa
    cols = {k: np.zeros(n) for k in ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps", "egr_flow_gps",
                                     "cyl_air_gps", "egr_valve_frac", "throttle_deg", "lambda_ratio",
                                     "vol_eff_frac", "fuel_d_gps", "intake_temp_c", "exhaust_temp_c",
                                     "egr_temp_c", "oil_temp_c", "coolant_dynamic_c", "fuel_effect_gps",
                                     "coolant_model_c", "q_net_kw")}
    sensed = t_c
    hook = heat_fuel if callable(heat_fuel) else None
    hf_arr = None if (heat_fuel is None or hook is not None) else np.nan_to_num(np.asarray(heat_fuel, float))
    hf_next = 0.0
    hf_total = None if heat_fuel_total is None else np.nan_to_num(np.asarray(heat_fuel_total, float))
    t_start = t_stop = -1e9
    was_on = False
    for k in range(n):
        now = k * dt_s
        if on[k] and not was_on:
            t_start = now
        if was_on and not on[k]:
            t_stop = now
        was_on = bool(on[k])
        t_int = float(th_mod.intake_temp_c(th, t_c, amb[k]))
        mq, t_ind = float(m_q[k]), float(tq[k])
        extra_fuel = extra_heat = 0.0
        if eff:  # effects see this step's operating point and the states at the step's start (as the plant)
            s = {"time_s": now, "dt_s": dt_s, "veh_speed_mps": float(vspd[k]), "accel_mps2": float(acc[k]),
                 "eng_speed_rpm": float(spd[k]), "eng_torque_nm": float(tq[k]), "eng_power_kw": float(p_kw[k]),
                 "eng_on": bool(on[k]), "coolant_temp_c": t_c, "oil_temp_c": t_oil, "ambient_temp_c": float(amb[k]),
                 "intake_temp_c": t_int, "soc_frac": float(soc[k]), "bat_current_a": float(cur[k]),
                 "bat_power_kw": float(pbat[k]), "fuel_rate_gps": mq if on[k] else 0.0,
                 "t_since_engine_start_s": now - t_start, "t_since_engine_stop_s": now - t_stop,
                 "t_since_mode_change_s": 0.0, "mode": 1 if on[k] else 0}
            loss = 0.0
            for e in eff:
                d = e(s) or {}
                extra_fuel += float(np.asarray(d.get("fuel_rate_gps", 0.0)))
                extra_heat += float(np.asarray(d.get("coolant_heat_kw", 0.0)))
                loss += float(np.asarray(d.get("eng_torque_loss_nm", 0.0)))
            if loss > 0 and on[k]:
                t_ind = float(tq[k]) + loss
                mq = float(emap.fuel_rate_gps(spd[k], t_ind))
                m_q[k] = mq
        r = mv.mvm_step(mvm, p_int_prev_kpa=p_prev, speed_rpm=spd[k], torque_nm=t_ind, max_torque_nm=tmax[k],
                        fuel_q_gps=mq, eng_on=bool(on[k]), coolant_temp_c=t_c, ambient_temp_c=amb[k],
                        intake_temp_c=t_int, dt_s=dt_s)
        p_prev = float(r["intake_press_kpa"])
        m_d = float(r["fuel_rate_d_gps"])
        fuel = max(0.5 * (m_d + mq) + extra_fuel, 0.0) if on[k] else 0.0
        hf = (hf_next if hook is not None else (float(hf_arr[k]) if hf_arr is not None else 0.0)) if on[k] else 0.0
        # as the plant: waste heat of the fuel it reports (plus the heat fuel, if any)
        f_heat = (max(float(hf_total[k]), 0.0) if on[k] else 0.0) if hf_total is not None else fuel + hf
        waste = max(f_heat * mvm.lhv_kj_per_g - p_kw[k], 0.0)
        for key in ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps", "egr_flow_gps", "cyl_air_gps",
                    "egr_valve_frac", "throttle_deg", "lambda_ratio", "vol_eff_frac"):
            cols[key][k] = float(r[key])
        cols["fuel_d_gps"][k] = m_d
        cols["fuel_effect_gps"][k] = extra_fuel
        cols["intake_temp_c"][k] = t_int
        # state update over the step (explicit Euler, as the plant); outputs are end-of-step states
        q = th_mod.coolant_heat_flows_kw(th, waste_kw=waste, coolant_temp_c=t_c, ambient_temp_c=amb[k],
                                         extra_kw=extra_heat)
        doil = float(th_mod.oil_temp_dot_c_per_s(th, oil_temp_c=t_oil, coolant_temp_c=t_c, ambient_temp_c=amb[k],
                                                 waste_kw=waste))
        t_exh_tgt = float(th_mod.exhaust_temp_target_c(th, p_kw[k], eng.max_power_kw, bool(on[k]), amb[k]))
        tau_exh = th.exhaust_temp_tau_s if on[k] else getattr(th, "exhaust_cooldown_tau_s", th.exhaust_temp_tau_s)
        t_exh = t_exh_tgt + (t_exh - t_exh_tgt) * math.exp(-dt_s / tau_exh)
        cols["egr_temp_c"][k] = float(th_mod.egr_temp_c(th, t_exh, t_c)) if on[k] else float(amb[k])
        cols["exhaust_temp_c"][k] = t_exh
        t_c += dt_s * float(q["q_net_kw"]) / th_mod.heat_capacity_kj_per_k(th)
        t_oil += dt_s * doil
        sensed = float(th_mod.sensor_step(th, sensed, t_c, dt_s))
        cols["oil_temp_c"][k] = t_oil
        cols["q_net_kw"][k] = float(q["q_net_kw"])
        cols["coolant_model_c"][k] = t_c
        cols["coolant_dynamic_c"][k] = sensed
        if hook is not None:
            row = {c: cols[c][k] for c in cols}
            row.update(eng_speed_rpm=float(spd[k]), eng_torque_nm=float(tq[k]), eng_power_kw=float(p_kw[k]),
                       ambient_temp_c=float(amb[k]), fuel_q_gps=mq, fuel_a_gps=fuel, eng_on=bool(on[k]))
            hf_next = float(hook(k, row))
    out = pd.DataFrame(cols)
    out["eng_speed_rpm"] = spd
    out["eng_torque_nm"] = tq
    out["eng_power_kw"] = p_kw
    out["ambient_temp_c"] = amb
    out["fuel_q_gps"] = m_q
    out["fuel_a_gps"] = np.where(on, np.maximum(averaged(out["fuel_d_gps"].to_numpy(), m_q)
                                                + out["fuel_effect_gps"].to_numpy(), 0.0), 0.0)
    out["eng_on"] = on
    return out.drop(columns=["fuel_effect_gps"])
