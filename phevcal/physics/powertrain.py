"""The multi-mode powertrain of Eq. (1): four shifting-drum states, their kinematics and limits.

Topology (paper Fig. 2): engine on the planetary carrier, MG1 (generator) on the sun, the ring
drives the final drive through r_p; MG2 (P3) on the drive shaft through r_e; final drive r_f.
r_pg = ring/sun. With w_w the wheel speed and T_dem the torque the wheels need:

| mode | (S1,S2) | speeds | torque balance at the wheel |
|---|---|---|---|
| EV          | (0,0) | w_ICE = w_gen = 0 | r_f r_e T_mot = T_dem |
| series      | (0,1) | w_ICE = w_gen (engine drives MG1 directly) | r_f r_e T_mot = T_dem, T_gen = -T_ICE |
| parallel    | (1,1) | (1+r_pg) r_e w_ICE = r_p r_pg w_mot (sun locked, w_gen = 0) | G_e T_ICE + r_f r_e T_mot = T_dem |
| power-split | (1,0) | (1+r_pg) w_ICE = (r_p r_pg / r_e) w_mot + w_gen | G_e T_ICE + r_f r_e T_mot = T_dem, T_gen = -T_ICE/(1+r_pg) |

Traction assist: in parallel and power-split, where MG2 at its limit cannot give the wheel torque,
the engine raises its torque at the speed already chosen (up to WOT); the battery then delivers a
different power than requested (``p_bat_kw`` is what it actually delivers).

with G_e = r_f r_p r_pg / (1 + r_pg). Note on the paper's Eq. (1): its parallel-mode torque term
``r_f r_p T_ICE`` and its power-split denominator ``(1 + r_p r_pg)`` do not conserve power with the
speed relations it states (engine power T_ICE w_ICE must equal the power reaching the ring); we use
the speed relations as printed and the torque ratio G_e that follows from them, so that
engine power = power at the ring (parallel) and = ring power + MG1 power (split).

Gear losses: one efficiency (``driveline.gear_efficiency_frac``) on the total wheel demand.
Braking beyond what MG2 (and the battery's charge limit) can recuperate goes to the friction brakes.
Traction MG2 cannot give is ``unmet_power_kw`` (and the point is not feasible).

All functions broadcast numpy arrays; ``mode`` may be an array (e.g. ``np.arange(4)`` on a last axis).
"""

from __future__ import annotations

import numpy as np

from phevcal.units import RADPS_PER_RPM, RPM_PER_RADPS

MODES = {"ev": 0, "series": 1, "parallel": 2, "power_split": 3}
MODE_NAMES = {v: k for k, v in MODES.items()}
DRUM_STATES = {0: (0, 0), 1: (0, 1), 2: (1, 1), 3: (1, 0)}  # mode -> (S1, S2), Eq. (1)
S1 = np.array([0, 0, 1, 1])
S2 = np.array([0, 1, 1, 0])
ALL_MODES = np.arange(4)

# first guesses of the electric path efficiency used to turn a battery-power request into an
# engine-power request (then refined with the actual maps, see solve_for_battery_power)
_ETA_PATH_GUESS = 0.88


def shaft_demand(veh, wheel_torque_nm):
    """Torque the powertrain must deliver before the gear losses (N*m at the wheel)."""
    eta = veh.driveline.gear_efficiency_frac
    t = np.asarray(wheel_torque_nm, float)
    return np.where(t > 0, t / eta, t * eta)


def resolve(veh, wheel_speed_radps, wheel_torque_nm, eng_power_kw_req, mode, *, aux_kw=None, soc_frac=None,
            eng_torque_loss_nm=0.0, with_fuel=True, shaft_torque_nm=None) -> dict:
    """Operating point for the given mode(s) and engine brake-power request (kW).

    The engine runs on the optimal operating line in series and power-split (within MG1's speed
    range in power-split), at the speed the wheels impose in parallel. ``eng_torque_loss_nm``: extra
    friction the engine overcomes (an effect): the map is read at brake torque + loss.
    """
    em, mot, gen = veh.engine_map, veh.mot_map, veh.gen_map
    rho = veh.driveline.r_pg
    ww = np.asarray(wheel_speed_radps, float)
    t_dem = shaft_demand(veh, wheel_torque_nm) if shaft_torque_nm is None else shaft_torque_nm
    mode = np.asarray(mode)
    aux = veh.aux_load_kw if aux_kw is None else aux_kw
    is_ev, is_ser, is_par = mode == 0, mode == 1, mode == 2
    is_spl = mode == 3
    p_req = np.asarray(eng_power_kw_req, float)
    p_e = np.where(is_ev, 0.0, np.minimum(np.maximum(p_req, 0.0), em.max_power_kw))
    ring_rpm = veh.ring_ratio * ww * RPM_PER_RADPS
    mot_rpm = veh.mot_ratio * ww * RPM_PER_RADPS
    # --- engine speed per mode
    s_ool = em._ool_s(p_e)
    g_max = gen.max_speed_rpm
    lo = (rho * ring_rpm - g_max) / (1 + rho)
    hi = (rho * ring_rpm + g_max) / (1 + rho)
    s_spl = np.minimum(np.maximum(s_ool, lo), hi)
    s_par = veh.eng_par_ratio * ww * RPM_PER_RADPS
    s_e = np.where(is_par, s_par, np.where(is_spl, s_spl, s_ool))
    s_e = np.where(is_ev, 0.0, s_e)
    s_floor = np.where(p_e > 0, em.min_speed_rpm, em.idle_speed_rpm)
    speed_ok = is_ev | ((s_e >= s_floor - 1e-6) & (s_e <= em.max_speed_rpm + 1e-6))
    w_e = s_e * RADPS_PER_RPM
    # --- engine torque (brake), within WOT minus the extra friction
    t_max = em._wot(s_e) - eng_torque_loss_nm
    t_e_req = p_e * 1000.0 / np.maximum(w_e, 1e-6)   # p_e = 0 wherever w_e = 0 (EV)
    t_e = np.minimum(t_e_req, np.maximum(t_max, 0.0))
    t_e = np.where(is_ev, 0.0, t_e)
    eng_ok = speed_ok & (t_e_req <= t_max + 1e-6)
    # --- traction assist: where MG2 alone cannot give the wheel torque, the engine (parallel and
    # power-split, mechanically coupled to the wheels) raises its torque at the same speed, up to WOT
    mot_rpm_abs = np.abs(mot_rpm)
    env_m = mot._env(mot_rpm_abs)
    t_assist = (t_dem - veh.mot_ratio * env_m) / veh.eng_par_ratio
    t_e = np.where((is_par | is_spl) & (t_assist > t_e), np.minimum(t_assist, np.maximum(t_max, 0.0)), t_e)
    # --- generator (MG1)
    s_g = np.where(is_ser, s_e, np.where(is_spl, (1 + rho) * s_e - rho * ring_rpm, 0.0))
    t_g = np.where(is_ser, -t_e, np.where(is_spl, -t_e / (1 + rho), 0.0))
    gen_ok = (np.abs(s_g) <= g_max + 1e-6) & (np.abs(t_g) <= gen._env(np.abs(s_g)) + 1e-6)
    # --- motor (MG2) takes the rest of the wheel torque
    t_eng_wheel = np.where(is_par | is_spl, veh.eng_par_ratio * t_e, 0.0)
    t_mot_need = (t_dem - t_eng_wheel) / veh.mot_ratio
    t_mot_need = np.where(t_mot_need < 0, t_mot_need * veh.driveline.regen_fraction_max, t_mot_need)
    w_m = mot_rpm * RADPS_PER_RPM
    t_chg = veh.battery.max_charge_kw * 1000.0 / np.maximum(w_m, 1e-3)
    t_mot = np.minimum(np.maximum(t_mot_need, -np.minimum(env_m, t_chg)), env_m)
    t_mot = np.where(mot_rpm > mot.max_speed_rpm, 0.0, t_mot)
    short = np.maximum(t_mot_need - t_mot, 0.0)           # traction MG2 cannot give
    unmet_kw = short * w_m / 1000.0
    brake_kw = np.maximum(t_mot - t_mot_need, 0.0) * w_m / 1000.0 * veh.driveline.gear_efficiency_frac
    mot_ok = (short <= 1e-4) & (mot_rpm <= mot.max_speed_rpm + 1e-6)
    # --- electrical balance
    p_mot = mot.elec_power_kw(mot_rpm, t_mot)
    p_gen = gen.elec_power_kw(s_g, t_g)
    p_bat = p_mot + p_gen + aux
    bat = veh.battery
    bat_ok = (p_bat <= bat.max_discharge_kw) & (p_bat >= -bat.max_charge_kw - 1e-6)
    if soc_frac is not None:
        u = bat._ocv(soc_frac)
        bat_ok = bat_ok & (u * u >= 4.0 * bat._rd(soc_frac) * np.maximum(p_bat, 0.0) * 1000.0)
    out = {
        "mode": np.broadcast_to(mode, p_bat.shape), "eng_on": ~is_ev if np.ndim(is_ev) else np.asarray(~is_ev),
        "eng_speed_rpm": s_e, "eng_torque_nm": t_e, "eng_power_kw": t_e * w_e / 1000.0,
        "gen_speed_rpm": s_g, "gen_torque_nm": t_g, "gen_power_kw": p_gen,
        "mot_speed_rpm": mot_rpm, "mot_torque_nm": t_mot, "mot_power_kw": p_mot,
        "p_bat_kw": p_bat, "unmet_power_kw": unmet_kw, "brake_power_kw": brake_kw,
        "eng_ok": eng_ok, "feasible": eng_ok & gen_ok & mot_ok & bat_ok,
        "limit_flags": {"engine": ~eng_ok, "mg1": ~gen_ok, "mg2": ~mot_ok, "battery": ~bat_ok},
    }
    if with_fuel:
        out["fuel_rate_gps"] = np.where(is_ev, 0.0, em.fuel_rate_gps(s_e, t_e + eng_torque_loss_nm))
    shape = np.broadcast_shapes(*(np.shape(v) for v in out.values() if not isinstance(v, dict)))
    for k, v in out.items():  # every output of the common shape (read-only views)
        if not isinstance(v, dict) and np.shape(v) != shape:
            out[k] = np.broadcast_to(v, shape)
    return out


def solve_for_battery_power(veh, wheel_speed_radps, wheel_torque_nm, p_bat_req_kw, mode=ALL_MODES, *,
                            aux_kw=None, soc_frac=None, eng_torque_loss_nm=0.0, ev_tol_kw=0.5) -> dict:
    """Operating point per mode that makes the battery deliver ``p_bat_req_kw`` (kW, + = discharge).

    Engine power is first guessed with a constant electric-path efficiency, then corrected once
    with the actual maps (one Newton step with slope -1). EV is feasible when the request covers
    what EV needs (``p_bat_req >= p_bat(EV) - ev_tol_kw``); the battery then delivers p_bat(EV).
    An engine mode whose engine would have to absorb power is not feasible.
    """
    aux = veh.aux_load_kw if aux_kw is None else aux_kw
    ww = np.asarray(wheel_speed_radps, float)
    t_dem = shaft_demand(veh, wheel_torque_nm)
    p_dem = t_dem * ww / 1000.0
    p_req = np.asarray(p_bat_req_kw, float)
    mode = np.asarray(mode)
    mot_rpm = veh.mot_ratio * ww * RPM_PER_RADPS
    # EV motor power (for the series guess)
    p_mot_ev = veh.mot_map.elec_power_kw(mot_rpm, t_dem / veh.mot_ratio)
    e = p_req - aux
    g_ser = (p_mot_ev + aux - p_req) / _ETA_PATH_GUESS
    g_mech = p_dem - np.where(e > 0, e * _ETA_PATH_GUESS, e / _ETA_PATH_GUESS)
    p_e0 = np.where(mode == 1, g_ser, g_mech)
    kw = dict(aux_kw=aux, soc_frac=soc_frac, eng_torque_loss_nm=eng_torque_loss_nm, shaft_torque_nm=t_dem)
    r0 = resolve(veh, ww, None, p_e0, mode, with_fuel=False, **kw)
    p_e1 = p_e0 + (r0["p_bat_kw"] - p_req)
    r = resolve(veh, ww, None, p_e1, mode, **kw)
    engine_mode = mode != 0
    ev_ok = r["p_bat_kw"] <= p_req + ev_tol_kw
    r["limits_ok"] = r["feasible"]          # component limits only (a mode request is honoured on this)
    r["feasible"] = r["feasible"] & np.where(engine_mode, p_e1 >= -1e-6, ev_ok)
    r["eng_power_req_kw"] = np.where(engine_mode, p_e1, 0.0)
    return r


def pick(d: dict, idx, n_modes: int = 4) -> dict:
    """Select along the last (mode) axis the entry ``idx`` of every array in ``d``."""
    idx = np.asarray(idx)
    full = idx.shape + (n_modes,)
    rows = np.arange(idx.shape[0]) if idx.ndim == 1 else None
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = pick(v, idx, n_modes)
            continue
        v = np.asarray(v)
        if v.ndim == 0:
            out[k] = np.broadcast_to(v, idx.shape)
        elif rows is not None and v.ndim == 2:   # (B, n) or (B, 1): plain fancy indexing
            out[k] = v[:, 0] if v.shape[1] == 1 else v[rows, idx]
        else:
            vb = np.broadcast_to(v, full)
            out[k] = np.take_along_axis(vb, idx[..., None], axis=-1)[..., 0]
    return out


def best_mode(r: dict, allowed=None):
    """Index of the feasible mode with the least fuel (EV first on ties); the least-unmet mode where none is."""
    fuel = np.where(r["feasible"], r["fuel_rate_gps"], np.inf)
    if allowed is not None:
        fuel = np.where(allowed, fuel, np.inf)
    k = np.argmin(fuel, axis=-1)
    none = ~np.any(np.isfinite(fuel), axis=-1)
    if np.any(none):
        pen = r["unmet_power_kw"] + 1e3 * (~r["eng_ok"])
        if allowed is not None:
            pen = np.where(allowed, pen, np.inf)
        k = np.where(none, np.argmin(pen, axis=-1), k)
    return k
