"""Engine mean-value model, Eq. (2)-(9) of the paper (``mvm`` = ``veh.engine.mvm``).

Units: pressures kPa, flows g/s, speeds rad/s (``w``), temperatures degC, angles deg.

How the plant uses it each step (``mvm_step``), given the operating point the powertrain resolved:

1. fresh air the torque needs: m_air = ṁ^q lambda_cmd L_th (the quasi-static map is the warm engine);
2. EGR target by load (warm engine only), valve opening from Eq. (4) at the current pressure;
3. steady manifold pressure from Eq. (7) with the cylinder charge (air + EGR); the manifold relaxes
   to it with the filling time constant tau = V_int c1 / (R T_int c2 w) (exact over the step);
4. Eq. (5): throttle flow = cylinder fresh air + manifold storage term (V_int/(R T_int)) dp/dt
   (the paper prints the storage term without d/dt);
5. throttle angle by inverting Eq. (3); upstream pressure p0 is ambient, or the boost a turbocharger
   supplies when the manifold pressure needs more than 0.95 p_amb (this engine is a turbo 1.5 L);
6. Eq. (2): ṁ^d = ṁ_at / (lambda_cmd L_th) [1 + mu ((T* - T_c)/(T* - T_c0))^xi] (bracket 1 once warm);
7. measured lambda = cylinder fresh air / (L_th ṁ^d). (The paper's Eq. (6) as printed divides the
   fuel by the storage term, which is not dimensionally an air-fuel ratio; we report the physical one.)
8. Eq. (8) p_exh = epsilon p_int, Eq. (9) eta_vol = s1 + s2 w + s3 w^3 + s4 p_int.
"""

from __future__ import annotations

import math

import numpy as np

from phevcal.units import KELVIN_OFFSET

BOOST_THRESHOLD_FRAC = 0.95


def throttle_area_m2(mvm, throttle_deg):
    """A(theta) = A_bore (1 - cos(theta - theta_0)) (Eq. 3, scaled by the bore area)."""
    a_bore = math.pi / 4.0 * (mvm.throttle_diameter_mm / 1000.0) ** 2
    th = np.radians(np.maximum(np.asarray(throttle_deg, float) - mvm.throttle_closed_deg, 0.0))
    return a_bore * (1.0 - np.cos(th))


def _psi(mvm, p_int_kpa, p0_kpa):
    g = mvm.gamma
    r = np.minimum(np.asarray(p_int_kpa, float) / p0_kpa, 1.0)
    return np.sqrt(np.maximum(2.0 * g / (g - 1.0) * (1.0 - r ** ((g - 1.0) / g)), 0.0))


def throttle_flow_gps(mvm, throttle_deg, p_int_kpa, ambient_temp_c, p0_kpa=None):
    """Eq. (3): ṁ_at = C_DV gamma^0.5 / sqrt(R T0) A(theta) p_int psi(p_int/p0)   (g/s)."""
    p0 = mvm.ambient_press_kpa if p0_kpa is None else p0_kpa
    t0 = np.asarray(ambient_temp_c, float) + KELVIN_OFFSET
    k = mvm.throttle_cd * math.sqrt(mvm.gamma) / np.sqrt(mvm.gas_constant_jpkgk * t0)
    return k * throttle_area_m2(mvm, throttle_deg) * np.asarray(p_int_kpa, float) * 1000.0 * _psi(mvm, p_int_kpa, p0) * 1000.0


def throttle_angle_deg(mvm, flow_gps, p_int_kpa, ambient_temp_c, p0_kpa=None):
    """Inverse of Eq. (3): the throttle angle that passes ``flow_gps`` (clipped to [theta_0, 90])."""
    p0 = mvm.ambient_press_kpa if p0_kpa is None else p0_kpa
    t0 = np.asarray(ambient_temp_c, float) + KELVIN_OFFSET
    k = mvm.throttle_cd * math.sqrt(mvm.gamma) / np.sqrt(mvm.gas_constant_jpkgk * t0)
    a_bore = math.pi / 4.0 * (mvm.throttle_diameter_mm / 1000.0) ** 2
    denom = k * a_bore * np.asarray(p_int_kpa, float) * 1e6 * _psi(mvm, p_int_kpa, p0)
    with np.errstate(divide="ignore", invalid="ignore"):
        one_minus_cos = np.where(denom > 0, np.asarray(flow_gps, float) / denom, 1.0)
    c = np.minimum(np.maximum(1.0 - one_minus_cos, 0.0), 1.0)
    return np.minimum(mvm.throttle_closed_deg + np.degrees(np.arccos(c)), 90.0)


def exhaust_press_kpa(mvm, p_int_kpa):
    """Eq. (8): p_exh = epsilon p_int."""
    return mvm.exhaust_press_ratio * np.asarray(p_int_kpa, float)


def egr_flow_gps(mvm, egr_valve_frac, p_int_kpa):
    """Eq. (4): ṁ_EGR = k vp p_exh sqrt(1 - p_int/p_exh) (orifice driven by the back-pressure)."""
    p_exh = exhaust_press_kpa(mvm, p_int_kpa)
    return mvm.egr_flow_coeff_gps_per_kpa * np.asarray(egr_valve_frac, float) * p_exh * math.sqrt(
        1.0 - 1.0 / mvm.exhaust_press_ratio)


def manifold_press_kpa(mvm, charge_gps, w_radps):
    """Eq. (7): p_int = (c1 ṁ + c3 w) / (c2 w) -- the steady manifold pressure for a cylinder charge."""
    w = np.maximum(np.asarray(w_radps, float), 1.0)
    return (mvm.c1 * np.asarray(charge_gps, float) + mvm.c3 * w) / (mvm.c2 * w)


def cylinder_charge_gps(mvm, p_int_kpa, w_radps):
    """Inverse of Eq. (7): the charge the cylinders pump at a manifold pressure (g/s)."""
    return np.asarray(w_radps, float) * np.maximum(mvm.c2 * np.asarray(p_int_kpa, float) - mvm.c3, 0.0) / mvm.c1


def manifold_tau_s(mvm, w_radps, intake_temp_c):
    """Filling time constant of the manifold, tau = V_int c1 / (R T_int c2 w)."""
    t = np.asarray(intake_temp_c, float) + KELVIN_OFFSET
    v_m3 = mvm.intake_volume_l / 1000.0
    # dp[kPa]/dt = (R T / V) * m[g/s] * 1e-6 ; the pumping law gives dm/dp = w c2 / c1 [g/s per kPa]
    return v_m3 * 1e6 * mvm.c1 / (mvm.gas_constant_jpkgk * t * mvm.c2 * np.maximum(np.asarray(w_radps, float), 1.0))


def storage_gps(mvm, dp_kpa, dt_s, intake_temp_c):
    """Manifold storage term (V_int / (R T_int)) dp/dt in g/s."""
    t = np.asarray(intake_temp_c, float) + KELVIN_OFFSET
    return (mvm.intake_volume_l / 1000.0) * np.asarray(dp_kpa, float) * 1e6 / (mvm.gas_constant_jpkgk * t * dt_s)


def volumetric_efficiency(mvm, w_radps, p_int_kpa):
    """Eq. (9): eta_vol = s1 + s2 w + s3 w^3 + s4 p_int."""
    w = np.asarray(w_radps, float)
    return mvm.s1 + mvm.s2 * w + mvm.s3 * w ** 3 + mvm.s4 * np.asarray(p_int_kpa, float)


def cold_factor(mvm, coolant_temp_c):
    """[1 + mu ((T* - T_c)/(T* - T_c0))^xi] of Eq. (2); 1 at or above T* (below T_c0 it keeps rising)."""
    x = (mvm.coolant_target_c - np.asarray(coolant_temp_c, float)) / (mvm.coolant_target_c - mvm.coolant_cold_ref_c)
    return 1.0 + mvm.mu * np.maximum(x, 0.0) ** mvm.xi


def fuel_dynamic_gps(mvm, throttle_air_gps, lambda_cmd, coolant_temp_c):
    """Eq. (2): ṁ^d = ṁ_at / (lambda L_th) [1 + mu (...)^xi]."""
    return np.maximum(np.asarray(throttle_air_gps, float), 0.0) / (np.asarray(lambda_cmd, float) * mvm.stoich_afr) \
        * cold_factor(mvm, coolant_temp_c)


def lambda_command(mvm, torque_nm, max_torque_nm):
    """ECU lambda target: 1, enriched linearly to ``lambda_enrich`` between the enrichment load and WOT."""
    load = np.asarray(torque_nm, float) / np.maximum(np.asarray(max_torque_nm, float), 1.0)
    x = np.minimum(np.maximum((load - mvm.lambda_enrich_load_frac) / (1.0 - mvm.lambda_enrich_load_frac), 0.0), 1.0)
    return 1.0 - (1.0 - mvm.lambda_enrich) * x


def egr_target_frac(mvm, load_frac, coolant_temp_c):
    """EGR share of the charge the ECU aims at: a part-load window (0 at idle and near WOT), warm engine only."""
    l = np.asarray(load_frac, float)
    window = np.minimum(np.maximum(np.minimum((l - 0.1) / 0.2, (0.85 - l) / 0.25), 0.0), 1.0)
    return np.where(np.asarray(coolant_temp_c, float) >= mvm.egr_enable_coolant_c, mvm.egr_max_frac * window, 0.0)


def mvm_step(mvm, *, p_int_prev_kpa, speed_rpm, torque_nm, max_torque_nm, fuel_q_gps, eng_on, coolant_temp_c,
             ambient_temp_c, intake_temp_c, dt_s) -> dict:
    """One step of the mean-value model (see the module docstring). Engine off: flows 0, p_int -> p_amb."""
    w = np.asarray(speed_rpm, float) * (math.pi / 30.0)
    lam = lambda_command(mvm, torque_nm, max_torque_nm)
    m_air = np.asarray(fuel_q_gps, float) * lam * mvm.stoich_afr
    load = np.asarray(torque_nm, float) / np.maximum(np.asarray(max_torque_nm, float), 1.0)
    x_egr = egr_target_frac(mvm, load, coolant_temp_c)
    m_egr_tgt = m_air * x_egr / (1.0 - x_egr)
    p_ss = manifold_press_kpa(mvm, m_air + m_egr_tgt, w)
    decay = np.exp(-dt_s / manifold_tau_s(mvm, w, intake_temp_c))
    p_on = p_ss + (p_int_prev_kpa - p_ss) * decay
    p_amb = mvm.ambient_press_kpa
    p_int = np.where(eng_on, p_on, p_amb)
    unit = egr_flow_gps(mvm, 1.0, p_int)
    vp = np.where(eng_on & (unit > 0), np.minimum(m_egr_tgt / np.maximum(unit, 1e-9), 1.0), 0.0)
    m_egr = np.where(eng_on, vp * unit, 0.0)
    store = storage_gps(mvm, p_int - p_int_prev_kpa, dt_s, intake_temp_c)
    m_at = np.where(eng_on, np.maximum(m_air + store, 0.0), 0.0)
    m_ac = np.where(eng_on, m_at + m_egr - store, 0.0)          # Eq. (5)
    p0 = np.maximum(p_amb, p_int / BOOST_THRESHOLD_FRAC)
    theta = np.where(eng_on, throttle_angle_deg(mvm, m_at, p_int, ambient_temp_c, p0), 0.0)
    m_d = np.where(eng_on, fuel_dynamic_gps(mvm, m_at, lam, coolant_temp_c), 0.0)
    fresh = np.maximum(m_ac - m_egr, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_meas = np.where(eng_on & (m_d > 1e-6), fresh / (mvm.stoich_afr * np.maximum(m_d, 1e-9)), 1.0)
    return {"intake_press_kpa": p_int, "exhaust_press_kpa": np.where(eng_on, exhaust_press_kpa(mvm, p_int), p_amb),
            "throttle_air_gps": m_at, "egr_flow_gps": m_egr, "cyl_air_gps": m_ac, "egr_valve_frac": vp,
            "throttle_deg": theta, "lambda_ratio": lam_meas, "lambda_cmd": np.where(eng_on, lam, 1.0),
            "vol_eff_frac": np.where(eng_on, volumetric_efficiency(mvm, w, p_int), 0.0),
            "fuel_rate_d_gps": m_d, "boost_press_kpa": np.where(eng_on, p0, p_amb)}
