"""A conventional vehicle's fuel model for speed-only logs, so the diagnosis is not PHEV-only.

When a log has only vehicle speed and fuel (the D3 Camry exports), the physics that can be driven
by it is the road load (phevcal.physics.road_load) and a Willans-line engine:

    P_wheel = road_load_power_kw(m, crr, cd, A, v, a)                      (kW)
    fuel    = idle_gps + max(P_wheel, 0) / (drive_eff · willans_eff · LHV)  while the engine runs

Road-load parameters come from a data file (``conventional_vehicles.toml``, each value with its
source or its reasoning); the two Willans parameters (idle fuel, marginal efficiency) are fitted
by least squares on the fit tests only (:func:`calibrate`), as the physics calibration would.
Everything this model leaves (transmission, cold start, fuel cut, the engine map) is what the
diagnosis is asked to find.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.physics.road_load import road_load_power_kw
from phevcal.units import GASOLINE_LHV_JPG

DATA = Path(__file__).with_name("conventional_vehicles.toml")


@dataclass
class ConventionalFuelModel:
    mass_kg: float
    crr: float
    cd: float
    frontal_area_m2: float
    inertia_mass_factor: float
    drive_eff: float
    idle_gps: float = 0.15
    willans_eff: float = 0.35
    source: str = ""

    def wheel_power_kw(self, sig) -> np.ndarray:
        return road_load_power_kw(self.mass_kg, self.crr, self.cd, self.frontal_area_m2,
                                  sig["veh_speed_mps"].to_numpy(float), sig["accel_mps2"].to_numpy(float),
                                  inertia_mass_factor=self.inertia_mass_factor)

    def _per_kw(self) -> float:
        return 1.0 / (self.drive_eff * self.willans_eff * GASOLINE_LHV_JPG / 1000.0)  # g/s per kW at the wheel

    def __call__(self, logged, sig) -> np.ndarray:
        p = np.maximum(self.wheel_power_kw(sig), 0.0)
        on = sig["eng_on"].to_numpy(float) > 0
        return np.where(on, self.idle_gps + p * self._per_kw(), 0.0)

    def params(self) -> dict:
        return {k: getattr(self, k) for k in ("mass_kg", "crr", "cd", "frontal_area_m2", "inertia_mass_factor",
                                              "drive_eff", "idle_gps", "willans_eff", "source")}


def load(name: str) -> ConventionalFuelModel:
    with open(DATA, "rb") as f:
        d = tomllib.load(f)
    if name not in d:
        raise PhevcalError(f"no conventional vehicle '{name}'", file=DATA, fix=f"use one of {sorted(d)}")
    v = d[name]
    return ConventionalFuelModel(**{k: v[k] for k in ("mass_kg", "crr", "cd", "frontal_area_m2",
                                                      "inertia_mass_factor", "drive_eff")}, source=v.get("source", ""))


def calibrate(model: ConventionalFuelModel, pairs) -> dict:
    """Least squares of (idle_gps, willans_eff) on engine-on rows of ``pairs`` = [(logged, sig), ...]."""
    xs, ys = [], []
    for logged, sig in pairs:
        on = sig["eng_on"].to_numpy(float) > 0
        p = np.maximum(model.wheel_power_kw(sig), 0.0)[on]
        xs.append(np.column_stack([np.ones(p.size), p]))
        ys.append(logged["fuel_rate_gps"].to_numpy(float)[on])
    X, y = np.concatenate(xs), np.concatenate(ys)
    (idle, slope), *_ = np.linalg.lstsq(X, y, rcond=None)
    if not slope > 0:
        raise PhevcalError("the fuel does not rise with wheel power in these logs", fix="check the speed/fuel channels")
    model.idle_gps = float(idle)
    model.willans_eff = float(1.0 / (slope * model.drive_eff * GASOLINE_LHV_JPG / 1000.0))
    e = y - X @ np.array([idle, slope])
    return {"idle_gps": model.idle_gps, "willans_eff": model.willans_eff, "rms_gps": float(np.sqrt(np.mean(e ** 2))),
            "n_rows": int(y.size)}
