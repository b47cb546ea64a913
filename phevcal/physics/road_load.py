"""Road load and the wheel demand for a speed trace.

    F = m k_rot a + m g crr cos(grade) [v > v_stand] + 1/2 rho cd A v^2 + m g sin(grade)
    T_wheel = F r_w,   P_wheel = F v,   w_wheel = v / r_w
"""

from __future__ import annotations

import numpy as np


def wheel_demand(veh, speed_mps, accel_mps2, grade_rad=0.0) -> dict:
    """Force (N), torque (N*m), power (kW) and wheel speed (rad/s) the road asks of the wheels."""
    rd = veh.road
    m = veh.mass_kg
    v = np.asarray(speed_mps, float)
    a = np.asarray(accel_mps2, float)
    rolling = np.where(v > rd.standstill_speed_mps, m * rd.gravity_mps2 * rd.crr, 0.0)
    if np.any(grade_rad):
        g = np.asarray(grade_rad, float)
        rolling = rolling * np.cos(g) + m * rd.gravity_mps2 * np.sin(g)
    force = m * veh.inertia_mass_factor * a + rolling + 0.5 * rd.air_density_kgpm3 * rd.cd * rd.frontal_area_m2 * v * v
    r = veh.wheel_radius_m
    return {"force_n": force, "torque_nm": force * r, "power_kw": force * v / 1000.0, "wheel_speed_radps": v / r}


def road_load_power_kw(mass_kg, crr, cd, frontal_area_m2, speed_mps, accel_mps2, *, inertia_mass_factor=1.0,
                       air_density_kgpm3=1.2, gravity_mps2=9.81):
    """The same balance from plain numbers (used by the benchmark baseline and hand checks)."""
    v = np.asarray(speed_mps, float)
    f = (mass_kg * inertia_mass_factor * np.asarray(accel_mps2, float) + np.where(v > 0, mass_kg * gravity_mps2 * crr, 0.0)
         + 0.5 * air_density_kgpm3 * cd * frontal_area_m2 * v * v)
    return f * v / 1000.0
