"""Engine quasi-static model: fuel rate from the speed x torque map, WOT curve, optimal operating line.

The map is ADVISOR's FC_PRIUS_JPN scaled to the vehicle's ratings (phevcal/vehicles/build_maps.py).
Outside the measured area: torque below the map's first row (0 .. 22.6 N*m) and speed below its
first row (idle 1000 rpm < 1300 rpm) are extrapolated linearly from the two nearest rows (fuel held
>= 0); negative torque (motoring, fuel cut) and a stopped engine burn no fuel.
"""

from __future__ import annotations

import numpy as np

from phevcal.physics.interp import UniformGrid1D, UniformGrid2D
from phevcal.units import RADPS_PER_RPM

MAP_SPEED_STEP_RPM = 25.0
MAP_TORQUE_STEP_NM = 2.5


class EngineMap:
    """Quasi-static engine: ``fuel_rate_gps(speed_rpm, torque_nm)`` (ṁ^q), ``max_torque_nm``, ``ool``."""

    def __init__(self, speed_rpm, torque_nm, fuel_gps, wot_speed_rpm, wot_nm, ct_nm, *, idle_speed_rpm,
                 min_speed_rpm, max_speed_rpm, max_power_kw, lhv_kj_per_g, ool_power_step_kw=0.5):
        spd = np.asarray(speed_rpm, float)
        trq = np.asarray(torque_nm, float)
        fuel = np.asarray(fuel_gps, float)
        # extend to torque 0 and to the idle speed (linear extrapolation, documented above)
        if trq[0] > 0:
            col0 = fuel[:, 0] - (fuel[:, 1] - fuel[:, 0]) * trq[0] / (trq[1] - trq[0])
            fuel = np.column_stack([np.maximum(col0, 0.0), fuel])
            trq = np.concatenate([[0.0], trq])
        if spd[0] > idle_speed_rpm:
            row0 = fuel[0] - (fuel[1] - fuel[0]) * (spd[0] - idle_speed_rpm) / (spd[1] - spd[0])
            fuel = np.vstack([np.maximum(row0, 0.0), fuel])
            spd = np.concatenate([[idle_speed_rpm], spd])
        self.src_speed_rpm, self.src_torque_nm, self.src_fuel_gps = spd, trq, fuel
        self.idle_speed_rpm = float(idle_speed_rpm)
        self.min_speed_rpm = float(min_speed_rpm)
        self.max_speed_rpm = float(max_speed_rpm)
        self.max_power_kw = float(max_power_kw)
        self.lhv_kj_per_g = float(lhv_kj_per_g)
        # uniform fine grids for fast lookups (bilinear of the source is preserved at its nodes)
        n_t = int(np.ceil((trq[-1] - trq[0]) / MAP_TORQUE_STEP_NM))
        t_hi = trq[0] + n_t * MAP_TORQUE_STEP_NM
        trq_ext = np.append(trq[:-1], t_hi) if t_hi > trq[-1] else trq
        n_s = int(np.ceil((spd[-1] - spd[0]) / MAP_SPEED_STEP_RPM))
        s_hi = spd[0] + n_s * MAP_SPEED_STEP_RPM
        spd_ext = np.append(spd[:-1], s_hi) if s_hi > spd[-1] else spd
        self._fuel = UniformGrid2D.resample(spd_ext, trq_ext, fuel, MAP_SPEED_STEP_RPM, MAP_TORQUE_STEP_NM)
        ws = np.asarray(wot_speed_rpm, float)
        self.wot_speed_rpm, self.wot_nm, self.ct_nm = ws, np.asarray(wot_nm, float), np.asarray(ct_nm, float)
        self._wot = UniformGrid1D.resample(ws, self.wot_nm, MAP_SPEED_STEP_RPM)
        self._ct = UniformGrid1D.resample(ws, self.ct_nm, MAP_SPEED_STEP_RPM)
        self._build_ool(ool_power_step_kw)

    # --- quasi-static map -------------------------------------------------------------------
    def fuel_rate_gps(self, speed_rpm, torque_nm):
        """ṁ^q (g/s): map value; 0 when the engine is stopped (speed <= 0) or motored (torque < 0)."""
        s = np.asarray(speed_rpm, float)
        t = np.asarray(torque_nm, float)
        f = self._fuel(s, np.maximum(t, 0.0))
        return np.where((s > 0) & (t >= 0), f, 0.0)

    def max_torque_nm(self, speed_rpm):
        """WOT torque (N*m), held at the edges of [min map speed, max speed]."""
        return self._wot(speed_rpm)

    def closed_throttle_torque_nm(self, speed_rpm):
        return self._ct(speed_rpm)

    def efficiency(self, speed_rpm, torque_nm):
        """Brake efficiency P / (ṁ LHV), fraction (0 where no fuel)."""
        p_kw = np.asarray(torque_nm, float) * np.asarray(speed_rpm, float) * RADPS_PER_RPM / 1000.0
        f = self.fuel_rate_gps(speed_rpm, torque_nm)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(f > 0, p_kw / (f * self.lhv_kj_per_g), 0.0)

    # --- optimal operating line -----------------------------------------------------------
    def _build_ool(self, step_kw: float):
        p = np.arange(0.0, self.max_power_kw + 1e-9, step_kw)
        s = np.arange(self.min_speed_rpm, self.max_speed_rpm + 1e-9, MAP_SPEED_STEP_RPM)
        w = s * RADPS_PER_RPM
        T = p[:, None] * 1000.0 / w[None, :]
        ok = T <= self.max_torque_nm(s)[None, :] + 1e-9
        F = np.where(ok, self._fuel(np.broadcast_to(s, T.shape), T), np.inf)
        k = np.argmin(F, axis=1)
        spd = s[k]
        spd = np.maximum.accumulate(spd)          # speed never falls as power rises (smooth OOL)
        spd[0] = self.idle_speed_rpm              # zero power: idle
        trq = p * 1000.0 / (spd * RADPS_PER_RPM)
        trq = np.minimum(trq, self.max_torque_nm(spd))
        self.ool_power_kw = p
        self.ool_speed_rpm_table = spd
        self.ool_torque_nm_table = trq
        self.ool_fuel_gps_table = self.fuel_rate_gps(spd, trq)
        self._ool_s = UniformGrid1D(0.0, step_kw, spd)
        self._ool_f = UniformGrid1D(0.0, step_kw, self.ool_fuel_gps_table)
        eff = self.efficiency(np.broadcast_to(s, T.shape), np.where(ok, T, 0.0))
        self.peak_efficiency = float(np.max(eff))
        i = np.unravel_index(np.argmax(eff), eff.shape)
        self.peak_efficiency_point = {"speed_rpm": float(s[i[1]]), "torque_nm": float(T[i]),
                                      "power_kw": float(p[i[0]])}

    def ool(self, power_kw):
        """(speed_rpm, torque_nm) on the optimal operating line for a brake power (kW, clipped to [0, max])."""
        p = np.minimum(np.maximum(np.asarray(power_kw, float), 0.0), self.max_power_kw)
        s = self._ool_s(p)
        return s, p * 1000.0 / (s * RADPS_PER_RPM)

    def ool_fuel_rate_gps(self, power_kw):
        """ṁ^q along the OOL (g/s) for a brake power (kW)."""
        p = np.minimum(np.maximum(np.asarray(power_kw, float), 0.0), self.max_power_kw)
        return self._ool_f(p)
