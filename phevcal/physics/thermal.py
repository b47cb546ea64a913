"""Coolant thermal balance, Eq. (10), with exhaust, radiator (thermostat) and cabin heat flows; oil state.

    m_ICE C_ICE dT_c/dt = (ṁ_f LHV - P_ICE) - (Q_exh + Q_rad + Q_cab) [- Q_conv] + Q_effects

Q_exh = exhaust_heat_frac * waste heat (the share leaving with the exhaust); Q_rad = UA_rad * x(T_c)
* (T_c - T_amb) with the thermostat opening x rising linearly from ``thermostat_open_c`` to
``thermostat_full_c``; Q_conv = UA_conv (T_c - T_amb) (block and hood); Q_cab = cabin heater demand
(grows as the ambient falls below the set point) times a valve that opens as the coolant warms.
Oil: C_oil dT_oil/dt = UA_oc (T_c - T_oil) + frac_fric * waste - UA_oa (T_oil - T_amb).
Coolant sensor: the logged coolant temperature is the coolant seen through a first-order sensor
lag ``coolant_sensor_tau_s`` (0 = no lag), :func:`sensor_step`.
All kW, degC; ``th`` = ``veh.engine.thermal``.
"""

from __future__ import annotations

import numpy as np


def waste_heat_kw(fuel_gps, lhv_kj_per_g, eng_power_kw):
    """Fuel power minus brake power (kW), >= 0."""
    return np.maximum(np.asarray(fuel_gps, float) * lhv_kj_per_g - np.asarray(eng_power_kw, float), 0.0)


def thermostat_opening(th, coolant_temp_c):
    x = (np.asarray(coolant_temp_c, float) - th.thermostat_open_c) / (th.thermostat_full_c - th.thermostat_open_c)
    return np.minimum(np.maximum(x, 0.0), 1.0)


def radiator_heat_kw(th, coolant_temp_c, ambient_temp_c):
    dt = np.asarray(coolant_temp_c, float) - np.asarray(ambient_temp_c, float)
    return th.radiator_ua_kw_per_k * thermostat_opening(th, coolant_temp_c) * np.maximum(dt, 0.0)


def convection_heat_kw(th, coolant_temp_c, ambient_temp_c):
    return th.convection_ua_kw_per_k * (np.asarray(coolant_temp_c, float) - np.asarray(ambient_temp_c, float))


def cabin_heat_kw(th, coolant_temp_c, ambient_temp_c):
    demand = np.minimum(np.maximum(th.cabin_heater_kw_per_k * (th.cabin_setpoint_c - np.asarray(ambient_temp_c, float)),
                                   0.0), th.cabin_heater_max_kw)
    valve = (np.asarray(coolant_temp_c, float) - th.cabin_heater_min_coolant_c) / (
        th.cabin_heater_full_coolant_c - th.cabin_heater_min_coolant_c)
    return demand * np.minimum(np.maximum(valve, 0.0), 1.0)


def exhaust_heat_kw(th, waste_kw):
    return th.exhaust_heat_frac * np.asarray(waste_kw, float)


def heat_capacity_kj_per_k(th):
    return th.mass_kg * th.cp_kj_per_kgk


def coolant_heat_flows_kw(th, *, waste_kw, coolant_temp_c, ambient_temp_c, extra_kw=0.0) -> dict:
    q_exh = exhaust_heat_kw(th, waste_kw)
    q_rad = radiator_heat_kw(th, coolant_temp_c, ambient_temp_c)
    q_cab = cabin_heat_kw(th, coolant_temp_c, ambient_temp_c)
    q_conv = convection_heat_kw(th, coolant_temp_c, ambient_temp_c)
    net = np.asarray(waste_kw, float) - (q_exh + q_rad + q_cab + q_conv) + extra_kw
    return {"q_exh_kw": q_exh, "q_rad_kw": q_rad, "q_cab_kw": q_cab, "q_conv_kw": q_conv, "q_net_kw": net}


def coolant_temp_dot_c_per_s(th, *, fuel_gps, lhv_kj_per_g, eng_power_kw, coolant_temp_c, ambient_temp_c,
                             extra_kw=0.0):
    """Eq. (10): dT_c/dt (K/s)."""
    w = waste_heat_kw(fuel_gps, lhv_kj_per_g, eng_power_kw)
    q = coolant_heat_flows_kw(th, waste_kw=w, coolant_temp_c=coolant_temp_c, ambient_temp_c=ambient_temp_c,
                              extra_kw=extra_kw)
    return q["q_net_kw"] / heat_capacity_kj_per_k(th)


def oil_temp_dot_c_per_s(th, *, oil_temp_c, coolant_temp_c, ambient_temp_c, waste_kw):
    q = (th.oil_coolant_ua_kw_per_k * (np.asarray(coolant_temp_c, float) - oil_temp_c)
         + th.oil_friction_heat_frac * np.asarray(waste_kw, float)
         - th.oil_ambient_ua_kw_per_k * (np.asarray(oil_temp_c, float) - ambient_temp_c))
    return q / th.oil_heat_capacity_kj_per_k


def exhaust_temp_target_c(th, eng_power_kw, max_power_kw, eng_on, ambient_temp_c):
    x = np.sqrt(np.minimum(np.maximum(np.asarray(eng_power_kw, float) / max_power_kw, 0.0), 1.0))
    return np.where(eng_on, th.exhaust_temp_idle_c + (th.exhaust_temp_full_c - th.exhaust_temp_idle_c) * x,
                    ambient_temp_c)


def intake_temp_c(th, coolant_temp_c, ambient_temp_c):
    return ambient_temp_c + th.intake_heating_frac * (np.asarray(coolant_temp_c, float) - ambient_temp_c)


def egr_temp_c(th, exhaust_temp_c, coolant_temp_c):
    return exhaust_temp_c - th.egr_cooler_effectiveness * (exhaust_temp_c - coolant_temp_c)


def sensor_step(th, sensed_c, coolant_temp_c, dt_s):
    """One step of the coolant sensor's first-order lag (exact for a coolant held over the step).

    ``sensed_c``: the reading at the step's start; returns the reading at its end. With
    ``coolant_sensor_tau_s == 0`` (or a parameter set predating it) the reading is the coolant itself.
    """
    tau = float(getattr(th, "coolant_sensor_tau_s", 0.0) or 0.0)
    t = np.asarray(coolant_temp_c, float)
    if tau <= 0.0:
        return t.copy() if t.ndim else float(t)
    a = 1.0 - np.exp(-float(dt_s) / tau)
    return np.asarray(sensed_c, float) + a * (t - np.asarray(sensed_c, float))


def sensor_lag_series(x, tau_s: float, dt_s: float, *, from_zero: bool = False) -> np.ndarray:
    """A whole series (1-D, or the columns of a 2-D array along axis 0) through the sensor's lag:
    :func:`sensor_step` applied step by step, ``y_k = y_{k-1} + a (x_k - y_{k-1})``,
    ``a = 1 - exp(-dt/tau)``. The reading starts at ``x[0]`` (a sensor settled at the start), or
    from a zero state with ``from_zero``. ``tau_s <= 0``: a copy of ``x``.
    """
    x = np.asarray(x, dtype=float)
    if tau_s <= 0 or x.size == 0:
        return x.copy()
    from scipy.signal import lfilter
    a = 1.0 - np.exp(-float(dt_s) / float(tau_s))
    if from_zero:
        return lfilter([a], [1.0, -(1.0 - a)], x, axis=0)
    return x[0] + lfilter([a], [1.0, -(1.0 - a)], x - x[0], axis=0)
