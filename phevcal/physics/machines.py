"""Electric machines (MG1 generator on the planetary's sun, MG2 drive motor on the shaft).

Electrical power = mechanical power + loss, both quadrants: motoring (T w > 0) draws more than the
shaft gives, generating (T w < 0) returns less. Loss maps are ADVISOR's (MC/GC_PRIUS_JPN) scaled to
the ratings; the torque envelope is min(max_torque, max_power / w) up to max speed.
"""

from __future__ import annotations

import numpy as np

from phevcal.physics.interp import UniformGrid1D, UniformGrid2D
from phevcal.units import RADPS_PER_RPM


class MachineMap:
    def __init__(self, name, speed_rpm, torque_nm, loss_kw, env_speed_rpm, env_nm, *, max_speed_rpm,
                 max_power_kw, max_torque_nm, speed_step_rpm=None, torque_step_nm=None):
        self.name = name
        spd, trq, loss = np.asarray(speed_rpm, float), np.asarray(torque_nm, float), np.asarray(loss_kw, float)
        self.src_speed_rpm, self.src_torque_nm, self.src_loss_kw = spd, trq, loss
        self.max_speed_rpm = float(max_speed_rpm)
        self.max_power_kw = float(max_power_kw)
        self.rated_torque_nm = float(max_torque_nm)
        ds = speed_step_rpm or (spd[-1] - spd[0]) / 240.0
        dt = torque_step_nm or (trq[-1] - trq[0]) / 120.0
        self._loss = UniformGrid2D.resample(spd, trq, loss, ds, dt)
        self._env = UniformGrid1D.resample(env_speed_rpm, env_nm, float(np.diff(env_speed_rpm)[0]))
        self.src_speed_min_rpm = float(spd[0])

    def loss_kw(self, speed_rpm, torque_nm):
        s = np.asarray(speed_rpm, float)
        if self.src_speed_min_rpm >= 0:  # map for w >= 0 only: losses are symmetric in speed
            s = np.abs(s)
        return self._loss(s, torque_nm)

    def elec_power_kw(self, speed_rpm, torque_nm):
        """Electrical power (kW): > 0 drawn from the bus when motoring, < 0 returned when generating."""
        mech = np.asarray(torque_nm, float) * np.asarray(speed_rpm, float) * (RADPS_PER_RPM / 1000.0)
        return mech + self.loss_kw(speed_rpm, torque_nm)

    def max_torque_nm(self, speed_rpm):
        """Envelope (N*m, >= 0) at |speed|; the generating limit is its negative."""
        return self._env(np.abs(np.asarray(speed_rpm, float)))

    def efficiency(self, speed_rpm, torque_nm):
        mech = np.asarray(torque_nm, float) * np.asarray(speed_rpm, float) * (RADPS_PER_RPM / 1000.0)
        el = self.elec_power_kw(speed_rpm, torque_nm)
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = np.where(mech > 0, mech / el, np.where(mech < 0, el / mech, 0.0))
        return np.where(np.isfinite(eta), eta, 0.0)

    def within_limits(self, speed_rpm, torque_nm, tol_nm=1e-6):
        s = np.asarray(speed_rpm, float)
        return (np.abs(s) <= self.max_speed_rpm + 1e-6) & (np.abs(torque_nm) <= self.max_torque_nm(s) + tol_nm)
