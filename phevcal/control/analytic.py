"""A small analytic powertrain with the ``evaluate_candidates`` signature.

For algorithm tests and benchmarks that must not depend on the physics calibration: a Willans-line
engine (fuel = (P_eng + P_loss) / (eta_w * LHV) while on), a constant-efficiency electric path,
road load of the paper's Table 1 vehicle, and a loss-free battery (SOC rate = -P_bat / (U * Q)).
Its optimal solutions are easy to reason about (e.g. with constant path efficiencies the best
constant lambda is known in closed form), which makes it a check on the ECMS / DP *algorithms*.
It is not a model of the paper's vehicle: the real kernel is phevcal.physics.quasi_static.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from phevcal.units import GASOLINE_LHV_JPG

ETA_WILLANS = 0.40
P_LOSS_KW = 4.0
P_ENG_MAX_KW = 100.0
ETA_ELEC = 0.90
P_BAT_MAX_KW = 60.0


def vehicle():
    """Parameters the controllers read (same attribute names as phevcal.vehicles)."""
    peak = ETA_WILLANS * P_ENG_MAX_KW / (P_ENG_MAX_KW + P_LOSS_KW)
    return SimpleNamespace(
        engine_map=SimpleNamespace(peak_efficiency=peak),
        battery=SimpleNamespace(capacity_ah=85.0, nominal_voltage_v=345.0, soc_min_frac=0.2, soc_max_frac=0.8,
                                p_discharge_max_kw=P_BAT_MAX_KW, p_charge_max_kw=P_BAT_MAX_KW),
        mass_kg=1830.0)


def demand_kw(speed_mps, accel_mps2):
    v = np.asarray(speed_mps, float)
    a = np.asarray(accel_mps2, float)
    f = 1830.0 * a + 1830.0 * 9.81 * 0.013 * (v > 0.1) + 0.5 * 1.2 * 0.325 * 2.3 * v ** 2
    return f * v / 1000.0


def soc_dot_per_s(p_bat_kw, soc_frac):
    return -np.asarray(p_bat_kw, float) * 1000.0 / (345.0 * 85.0 * 3600.0) + 0.0 * np.asarray(soc_frac, float)


def power_feasible(p_bat_kw, soc_frac):
    return np.abs(np.asarray(p_bat_kw, float)) <= P_BAT_MAX_KW + 1e-9 + 0.0 * np.asarray(soc_frac, float)


def evaluate_candidates(veh, speed_mps, accel_mps2, p_bat_kw, soc_frac):
    p_dem = demand_kw(speed_mps, accel_mps2)
    p_req = np.asarray(p_bat_kw, float)
    p_dem, p_req, soc = np.broadcast_arrays(p_dem, p_req, np.asarray(soc_frac, float))
    wheel_from_bat = np.where(p_req > 0, p_req * ETA_ELEC, p_req / ETA_ELEC)
    p_eng = p_dem - wheel_from_bat
    ev = p_eng <= 1e-6
    # engine off: the battery delivers exactly the demand (regeneration when braking)
    p_ev = np.where(p_dem > 0, p_dem / ETA_ELEC, p_dem * ETA_ELEC)
    p_bat = np.where(ev, np.maximum(p_ev, -P_BAT_MAX_KW), p_req)
    p_eng = np.where(ev, 0.0, p_eng)
    fuel = np.where(ev, 0.0, (p_eng + P_LOSS_KW) * 1e3 / (ETA_WILLANS * GASOLINE_LHV_JPG))
    feasible = (p_eng <= P_ENG_MAX_KW) & (p_bat <= P_BAT_MAX_KW + 1e-9)
    return {"fuel_rate_gps": fuel, "mode": np.where(ev, 0, 3), "eng_speed_rpm": np.where(ev, 0.0, 2000.0),
            "eng_torque_nm": np.where(ev, 0.0, p_eng * 1e3 / (2000 * np.pi / 30)), "eng_power_kw": p_eng,
            "p_bat_kw": p_bat, "feasible": feasible, "soc_dot_per_s": soc_dot_per_s(p_bat, soc)}
