"""Battery equivalent circuit (OCV and internal resistance vs SOC) and the SOC dynamics of Eq. (21).

    I = (U_oc - sqrt(U_oc^2 - 4 R P)) / (2 R)          (A, positive = discharge, P in W)
    dSOC/dt = -I / (3600 C)                             (1/s, SOC as a fraction; Eq. 21 in %)

R is the discharge resistance for P > 0 and the charge resistance for P < 0 (ADVISOR ESS_NIMH6).
A power above U_oc^2 / (4 R) cannot be delivered: the current is then taken at that maximum and
``power_feasible`` says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phevcal.physics.interp import UniformGrid1D


@dataclass(frozen=True)
class BatteryModel:
    soc_frac: np.ndarray
    ocv_v_table: np.ndarray
    r_dis_ohm_table: np.ndarray
    r_chg_ohm_table: np.ndarray
    capacity_ah: float
    nominal_voltage_v: float
    cells_in_series: int
    soc_min_frac: float
    soc_max_frac: float
    max_discharge_kw: float
    max_charge_kw: float

    def __post_init__(self):
        step = float(np.min(np.diff(self.soc_frac))) / 4
        object.__setattr__(self, "_ocv", UniformGrid1D.resample(self.soc_frac, self.ocv_v_table, step))
        object.__setattr__(self, "_rd", UniformGrid1D.resample(self.soc_frac, self.r_dis_ohm_table, step))
        object.__setattr__(self, "_rc", UniformGrid1D.resample(self.soc_frac, self.r_chg_ohm_table, step))

    @property
    def energy_kwh(self) -> float:
        return self.capacity_ah * self.nominal_voltage_v / 1000.0


def ocv_v(bat: BatteryModel, soc_frac):
    return bat._ocv(soc_frac)


def r_ohm(bat: BatteryModel, soc_frac, p_bat_kw=1.0):
    """Internal resistance (ohm): discharge value for p >= 0, charge value for p < 0."""
    return np.where(np.asarray(p_bat_kw) >= 0, bat._rd(soc_frac), bat._rc(soc_frac))


def current_a(bat: BatteryModel, p_bat_kw, soc_frac):
    """Terminal current (A, + = discharge) for a terminal power (kW), Eq. (21)."""
    u = ocv_v(bat, soc_frac)
    r = r_ohm(bat, soc_frac, p_bat_kw)
    disc = u * u - 4.0 * r * np.asarray(p_bat_kw, float) * 1000.0
    return (u - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * r)


def power_feasible(bat: BatteryModel, p_bat_kw, soc_frac):
    u = ocv_v(bat, soc_frac)
    r = r_ohm(bat, soc_frac, p_bat_kw)
    p = np.asarray(p_bat_kw, float)
    return (u * u - 4.0 * r * p * 1000.0 >= 0) & (p <= bat.max_discharge_kw) & (p >= -bat.max_charge_kw)


def soc_dot_per_s(bat: BatteryModel, p_bat_kw, soc_frac):
    """dSOC/dt (fraction per second), Eq. (21)."""
    return -current_a(bat, p_bat_kw, soc_frac) / (3600.0 * bat.capacity_ah)


def terminal_voltage_v(bat: BatteryModel, current, soc_frac):
    i = np.asarray(current, float)
    return ocv_v(bat, soc_frac) - i * r_ohm(bat, soc_frac, i)
