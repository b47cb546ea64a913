"""The dyno driver: PI on the speed error with a feed-forward of the trace's road-load force.

The driver sees the reference trace (speed and acceleration, with a short preview, as a human
driver watching the driver's aid does) and commands a wheel force

    F_cmd = F_ff(v_ref, a_ref) + m_eff * (kp * e + ki * ∫e dt),   e = v_ref - v

where F_ff is the nominal road-load force (the driver's learned feel for the car, computed with
the *nominal* vehicle), while the roller speed follows the *true* vehicle's dynamics

    m_eff_true * dv/dt = F_cmd - F_road_true(v).

Traction is limited by the powertrain's wheel power and force; braking is not (friction brakes).
A small seeded Ornstein-Uhlenbeck pedal noise makes every test a slightly different drive, as
on a real dyno. Parameters are data (``driver.toml``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

DRIVER_FILE = Path(__file__).with_name("driver.toml")


def load_driver_params(path=None) -> dict:
    p = Path(path) if path is not None else DRIVER_FILE
    try:
        with open(p, "rb") as f:
            d = tomllib.load(f)
    except FileNotFoundError:
        raise PhevcalError("driver parameter file not found", file=p, fix="give an existing TOML") from None
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML: {e}", file=p, fix="correct the TOML syntax") from None
    return d["driver"]


def road_force_n(veh, speed_mps, accel_mps2=0.0):
    from phevcal.physics import road_load
    return np.asarray(road_load.wheel_demand(veh, speed_mps, accel_mps2)["force_n"], dtype=float)


def effective_mass_kg(veh) -> float:
    """Inertial mass the road-load model uses (mass plus rotating inertia, if it models any)."""
    return float(road_force_n(veh, 10.0, 1.0) - road_force_n(veh, 10.0, 0.0))


class RoadForce:
    """Fast scalar road force F(v) = f0 [v > v_stand] + c2 v^2 at zero acceleration, with f0 and c2
    read off ``phevcal.physics.road_load`` (probed at 10 and 20 m/s, checked at 15 m/s), so that the
    physics stays the one source of the road-load law."""

    def __init__(self, veh):
        f10, f15, f20 = (float(road_force_n(veh, v, 0.0)) for v in (10.0, 15.0, 20.0))
        self.c2 = (f20 - f10) / 300.0
        self.f0 = f10 - 100.0 * self.c2
        self.v_stand = float(getattr(veh.road, "standstill_speed_mps", 0.0))
        if abs(self.f0 + 225.0 * self.c2 - f15) > 1e-6 * max(1.0, abs(f15)):
            raise PhevcalError("road load is not of the form f0 + c2 v^2; the driver's fast path does not apply",
                               fix="extend phevcal.synth.driver.RoadForce")

    def __call__(self, v: float) -> float:
        return (self.f0 if v > self.v_stand else 0.0) + self.c2 * v * v


class Driver:
    """PI + feed-forward speed tracker over a forward longitudinal model of the true vehicle.

    Vectorised: ``v_ref``/``a_ref`` may be arrays of shape (B,) (B drives at once, one noise
    generator each); with scalars it steps one drive.
    """

    def __init__(self, veh_nominal, veh_true, rng, params: dict | None = None):
        self.p = dict(load_driver_params()) if params is None else dict(params)
        self.veh_nom = veh_nominal
        self.veh_true = veh_true
        self.m_nom = effective_mass_kg(veh_nominal)
        self.m_true = effective_mass_kg(veh_true)
        self.road_nom = RoadForce(veh_nominal)
        self.road_true = RoadForce(veh_true)
        self.rngs = list(rng) if isinstance(rng, (list, tuple)) else [rng]
        self.reset()

    def reset(self):
        B = len(self.rngs)
        self.v = np.zeros(B)
        self.integ = np.zeros(B)
        self.noise_n = np.zeros(B)

    def step(self, v_ref, a_ref, dt_s: float, *, traction_limit_n: float | None = None):
        """Advance one step; returns (speed_mps, accel_mps2) of the roller over the step."""
        p = self.p
        scalar = np.ndim(v_ref) == 0
        v_ref = np.broadcast_to(np.asarray(v_ref, float), self.v.shape)
        a_ref = np.broadcast_to(np.asarray(a_ref, float), self.v.shape)
        v0 = self.v
        standing = (v_ref <= 0.0) & (v0 < p["stop_speed_mps"])
        e = v_ref - v0
        self.integ = np.where(standing, 0.0, np.clip(self.integ + e * dt_s, -p["integ_limit_m"], p["integ_limit_m"]))
        rn = self.road_nom
        f_ff = self.m_nom * a_ref + np.where(v_ref > rn.v_stand, rn.f0, 0.0) + rn.c2 * v_ref * v_ref
        # OU pedal noise (force), seeded per drive
        th = dt_s / p["noise_tau_s"]
        z = np.array([g.standard_normal() for g in self.rngs])
        self.noise_n = self.noise_n - th * self.noise_n + np.sqrt(2 * th) * p["noise_force_n"] * z
        f_cmd = f_ff + self.m_nom * (p["kp_per_s"] * e + p["ki_per_s2"] * self.integ) + self.noise_n
        f_max = p["max_wheel_power_kw"] * 1e3 / np.maximum(v0, 1.0)
        f_max = np.minimum(f_max, p["max_wheel_force_n"] if traction_limit_n is None else traction_limit_n)
        f_cmd = np.minimum(f_cmd, f_max)
        rt = self.road_true
        f_road = np.where(v0 > rt.v_stand, rt.f0, 0.0) + rt.c2 * v0 * v0
        a = (f_cmd - f_road) / self.m_true
        v_new = v0 + a * dt_s
        neg = v_new < 0.0
        a = np.where(neg, -v0 / dt_s, a)
        v_new = np.where(neg, 0.0, v_new)
        # standing: brake held
        a = np.where(standing, -v0 / dt_s, a)
        v_new = np.where(standing, 0.0, v_new)
        self.v = v_new
        if scalar and v_new.size == 1:
            return float(v_new[0]), float(a[0])
        return v_new.copy(), a
