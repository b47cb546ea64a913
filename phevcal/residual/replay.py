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
temperature as ``coolant_dynamic_c`` (the residual target is measured minus this).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

ENG_ON_RPM = 400.0  # a logged engine speed above this is a running engine


def replay(vehicle, frame: pd.DataFrame, *, dt_s: float = 1.0, start: dict | None = None,
           effects=(), params_override=None) -> pd.DataFrame:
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
    m_q = np.where(on, emap.fuel_rate_gps(spd, tq), 0.0)
    tmax = emap.max_torque_nm(spd)
    p_kw = tq * spd * (math.pi / 30.0) / 1000.0
    eff = effects_from_list(effects) if effects and isinstance(next(iter(effects)), dict) else list(effects)
    for e in eff:
        if hasattr(e, "reset"):
            e.reset()
    t_c = float(start.get("coolant_temp_c", 20.0))
    t_oil = float(start.get("oil_temp_c", t_c))
    t_exh = float(amb[0]) if not on[0] else float(th_mod.exhaust_temp_target_c(th, p_kw[0], eng.max_power_kw, True, amb[0]))
    p_prev = mvm.ambient_press_kpa
    cols = {k: np.zeros(n) for k in ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps", "egr_flow_gps",
                                     "cyl_air_gps", "egr_valve_frac", "throttle_deg", "lambda_ratio",
                                     "vol_eff_frac", "fuel_d_gps", "intake_temp_c", "exhaust_temp_c",
                                     "egr_temp_c", "oil_temp_c", "coolant_dynamic_c", "fuel_effect_gps")}
    t_start = t_stop = -1e9
    was_on = False
    decay_exh = 1.0 - math.exp(-dt_s / th.exhaust_temp_tau_s)
    for k in range(n):
        now = k * dt_s
        if on[k] and not was_on:
            t_start = now
        if was_on and not on[k]:
            t_stop = now
        was_on = bool(on[k])
        t_int = float(th_mod.intake_temp_c(th, t_c, amb[k]))
        r = mv.mvm_step(mvm, p_int_prev_kpa=p_prev, speed_rpm=spd[k], torque_nm=tq[k], max_torque_nm=tmax[k],
                        fuel_q_gps=m_q[k], eng_on=bool(on[k]), coolant_temp_c=t_c, ambient_temp_c=amb[k],
                        intake_temp_c=t_int, dt_s=dt_s)
        p_prev = float(r["intake_press_kpa"])
        m_d = float(r["fuel_rate_d_gps"])
        extra_fuel = extra_heat = 0.0
        if eff:
            s = {"time_s": now, "dt_s": dt_s, "veh_speed_mps": float(frame["veh_speed_mps"].iat[k])
                 if "veh_speed_mps" in frame else 0.0, "accel_mps2": 0.0, "eng_speed_rpm": spd[k],
                 "eng_torque_nm": tq[k], "eng_power_kw": p_kw[k], "eng_on": float(on[k]), "coolant_temp_c": t_c,
                 "oil_temp_c": t_oil, "ambient_temp_c": amb[k], "intake_temp_c": t_int,
                 "soc_frac": float(frame["soc_frac"].iat[k]) if "soc_frac" in frame else 0.5,
                 "bat_current_a": float(frame["bat_current_a"].iat[k]) if "bat_current_a" in frame else 0.0,
                 "bat_power_kw": 0.0, "fuel_rate_gps": float(averaged(m_d, m_q[k])),
                 "t_since_engine_start_s": now - t_start, "t_since_engine_stop_s": now - t_stop,
                 "t_since_mode_change_s": 0.0, "mode": 0}
            for e in eff:
                d = e(s) or {}
                extra_fuel += float(np.asarray(d.get("fuel_rate_gps", 0.0))) if on[k] else 0.0
                extra_heat += float(np.asarray(d.get("coolant_heat_kw", 0.0)))
        waste = float(th_mod.waste_heat_kw(m_d + extra_fuel, mvm.lhv_kj_per_g, p_kw[k]) if on[k] else 0.0)
        for key in ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps", "egr_flow_gps", "cyl_air_gps",
                    "egr_valve_frac", "throttle_deg", "lambda_ratio", "vol_eff_frac"):
            cols[key][k] = float(r[key])
        cols["fuel_d_gps"][k] = m_d
        cols["fuel_effect_gps"][k] = extra_fuel
        cols["intake_temp_c"][k] = t_int
        cols["exhaust_temp_c"][k] = t_exh
        cols["egr_temp_c"][k] = float(th_mod.egr_temp_c(th, t_exh, t_c))
        cols["oil_temp_c"][k] = t_oil
        # state update over the step (explicit Euler, as a 1 s plant step)
        dtc = float(th_mod.coolant_temp_dot_c_per_s(th, fuel_gps=(m_d + extra_fuel) if on[k] else 0.0,
                                                    lhv_kj_per_g=mvm.lhv_kj_per_g,
                                                    eng_power_kw=p_kw[k] if on[k] else 0.0,
                                                    coolant_temp_c=t_c, ambient_temp_c=amb[k], extra_kw=extra_heat))
        doil = float(th_mod.oil_temp_dot_c_per_s(th, oil_temp_c=t_oil, coolant_temp_c=t_c, ambient_temp_c=amb[k],
                                                 waste_kw=waste))
        t_c += dt_s * dtc
        t_oil += dt_s * doil
        t_exh += decay_exh * (float(th_mod.exhaust_temp_target_c(th, p_kw[k], eng.max_power_kw, bool(on[k]),
                                                                 amb[k])) - t_exh)
        cols["coolant_dynamic_c"][k] = t_c
    out = pd.DataFrame(cols)
    out["eng_speed_rpm"] = spd
    out["eng_torque_nm"] = tq
    out["eng_power_kw"] = p_kw
    out["ambient_temp_c"] = amb
    out["fuel_q_gps"] = m_q
    out["fuel_a_gps"] = np.where(on, averaged(out["fuel_d_gps"].to_numpy(), m_q) + out["fuel_effect_gps"].to_numpy(), 0.0)
    out["eng_on"] = on
    return out.drop(columns=["fuel_effect_gps"])
