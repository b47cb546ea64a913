"""Built-in structure of the true vehicle that the nominal physics model lacks.

Each is an effect in the sense of docs/CONTRACTS.md (``effect(s) -> dict``, vectorised over
arrays of shape (B,), state reset by ``reset()``), with its parameters in ``truth.toml``:

* :class:`FuelFilm` — wall-wetting fuel transport on the intake port (Aquino's x-τ model).
  A fraction ``X`` of the injected fuel lands on the port wall and evaporates from the film with
  time constant ``τ``; both grow on a cold wall. The ECU compensates (it injects so that the
  cylinder receives what the engine needs), so the *injected* fuel, which the dyno's fuel meter
  measures, overshoots on tip-in and after each engine start (the film must be built) and
  undershoots on tip-out; the film left at engine stop is lost (purged to the canister).
* :class:`OilFriction` — engine friction that rises as the oil is cold (viscosity roughly
  Arrhenius in temperature), on top of what the nominal model's friction holds. If the plant does
  not report an oil temperature the effect integrates its own oil node, warmed by the coolant.
* :class:`MapDeviation` — the true engine's fuel map differs from the data-sheet map by a
  smooth, seeded offset in speed and torque (production spread of a few percent).

The coolant sensor lag is part of the sensor model (``sensors.toml``), not an effect.
"""

from __future__ import annotations

import numpy as np


def _arr(x, default=0.0):
    return np.asarray(default if x is None else x, dtype=float)


class FuelFilm:
    """Wall-wetting film; returns the injected-minus-demanded fuel (g/s) as ``fuel_rate_gps``."""

    name = "fuel_film"

    def __init__(self, x_warm=0.25, tau_warm_s=0.35, x_cold_gain=1.2, tau_cold_k=28.0,
                 t_warm_c=90.0, x_max=0.7, tau_max_s=6.0):
        self.x_warm, self.tau_warm_s = float(x_warm), float(tau_warm_s)
        self.x_cold_gain, self.tau_cold_k = float(x_cold_gain), float(tau_cold_k)
        self.t_warm_c, self.x_max, self.tau_max_s = float(t_warm_c), float(x_max), float(tau_max_s)
        self.reset()

    def reset(self):
        self.film_g = None
        self.last_injected_gps = None

    def params(self, coolant_c):
        cold = np.clip((self.t_warm_c - coolant_c) / 70.0, 0.0, 2.0)
        x = np.minimum(self.x_warm * (1.0 + self.x_cold_gain * cold), self.x_max)
        tau = np.minimum(self.tau_warm_s * np.exp(np.maximum(self.t_warm_c - coolant_c, 0.0) / self.tau_cold_k),
                         self.tau_max_s)
        return x, tau

    def __call__(self, s):
        dt = float(s["dt_s"])
        m_d = np.maximum(_arr(s["fuel_rate_gps"]), 0.0)
        on = _arr(s["eng_on"]) > 0.5
        if self.film_g is None or np.shape(self.film_g) != np.shape(m_d):
            self.film_g = np.zeros(np.shape(m_d))
        x, tau = self.params(_arr(s["coolant_temp_c"], 90.0))
        # implicit step of dm/dt = X*inj - m/tau; inject so that the cylinder gets m_d
        denom = 1.0 - x + dt * x / (tau + dt)
        inj = np.maximum((m_d - self.film_g / (tau + dt)) / denom, 0.0)
        inj = np.where(on, inj, 0.0)
        film_new = (self.film_g + dt * x * inj) / (1.0 + dt / tau)
        # engine stopped: the film is purged (lost), the next start builds it again
        self.film_g = np.where(on, film_new, 0.0)
        self.last_injected_gps = inj
        return {"fuel_rate_gps": np.where(on, inj - m_d, 0.0)}


class OilFriction:
    """Extra friction torque from cold oil: c0 * (exp((T_ref - T_oil)/T_scale) - 1) * speed factor."""

    name = "oil_friction"

    def __init__(self, c0_nm=1.6, t_ref_c=90.0, t_scale_k=38.0, max_nm=22.0, speed_ref_rpm=3000.0,
                 oil_tau_s=420.0, oil_offset_k=-4.0):
        self.c0_nm, self.t_ref_c, self.t_scale_k = float(c0_nm), float(t_ref_c), float(t_scale_k)
        self.max_nm, self.speed_ref_rpm = float(max_nm), float(speed_ref_rpm)
        self.oil_tau_s, self.oil_offset_k = float(oil_tau_s), float(oil_offset_k)
        self.reset()

    def reset(self):
        self.oil_c = None

    def oil_temp(self, s):
        """The plant's oil temperature if it has one, else this effect's own oil node."""
        cool = _arr(s["coolant_temp_c"], 90.0)
        if s.get("oil_temp_c") is not None and np.all(np.isfinite(_arr(s.get("oil_temp_c")))):
            self.oil_c = _arr(s["oil_temp_c"])
            return self.oil_c
        if self.oil_c is None or np.shape(self.oil_c) != np.shape(cool):
            self.oil_c = np.array(cool, dtype=float, copy=True)
        dt = float(s["dt_s"])
        target = cool + self.oil_offset_k
        self.oil_c = target + (self.oil_c - target) * np.exp(-dt / self.oil_tau_s)
        return self.oil_c

    def __call__(self, s):
        oil = self.oil_temp(s)
        on = _arr(s["eng_on"]) > 0.5
        n = np.maximum(_arr(s["eng_speed_rpm"]), 0.0)
        extra = self.c0_nm * (np.exp((self.t_ref_c - oil) / self.t_scale_k) - 1.0)
        extra = np.clip(extra, 0.0, self.max_nm) * (0.6 + 0.4 * n / self.speed_ref_rpm)
        return {"eng_torque_loss_nm": np.where(on, extra, 0.0)}


class MapDeviation:
    """Fuel-map offset of this unit: multiplier 1 + a0 + a_n*(n-n0)/n_s + a_t*(T-T0)/T_s (seeded)."""

    name = "map_deviation"

    def __init__(self, a0=0.0, a_speed=0.0, a_torque=0.0, speed0_rpm=2500.0, speed_scale_rpm=2000.0,
                 torque0_nm=100.0, torque_scale_nm=100.0):
        self.a0, self.a_speed, self.a_torque = float(a0), float(a_speed), float(a_torque)
        self.n0, self.ns = float(speed0_rpm), float(speed_scale_rpm)
        self.t0, self.ts = float(torque0_nm), float(torque_scale_nm)

    def reset(self):
        pass

    def __call__(self, s):
        n = _arr(s["eng_speed_rpm"])
        t = _arr(s["eng_torque_nm"])
        k = self.a0 + self.a_speed * (n - self.n0) / self.ns + self.a_torque * (t - self.t0) / self.ts
        k = np.clip(k, -0.15, 0.15)
        on = _arr(s["eng_on"]) > 0.5
        return {"fuel_rate_gps": np.where(on, k * np.maximum(_arr(s["fuel_rate_gps"]), 0.0), 0.0)}


STRUCTURES = {"fuel_film": FuelFilm, "oil_friction": OilFriction, "map_deviation": MapDeviation}
