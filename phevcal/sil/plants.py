"""The vehicle side of the SIL bench: a plant that steps at 1 s and reports what the DBC carries.

``make_plant(spec)`` accepts:

``physics``   the nominal ``phevcal.physics.plant.PhysicsPlant`` of ``phevcal/vehicles/paper_phev.toml``
``analytic``  the small analytic powertrain of ``phevcal.control.analytic`` (Willans engine,
              constant electric efficiency, loss-free battery) -- for fast tests of the bench
              itself; it is not a model of the paper's vehicle
``NAME[@VERSION]`` or a path: a hybrid plant artifact (``phevcal.plant.load_plant``)

Every plant offers: ``veh``, ``dt_s``, ``name``, ``fingerprint`` (identifies the plant a
strategy artifact was built for), ``candidates`` (the quasi-static kernel the ECMS core uses, or
None for the physics default), ``reset()``, ``demand_power_kw(v, a)`` and ``step(v, a, p_bat_req_kw,
mode_req) -> dict`` with at least ``soc_frac, fuel_rate_gps, eng_power_kw, coolant_temp_c,
eng_on, mode, bat_power_kw, demand_power_kw``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_json

SOC0_FRAC = 0.34  # the paper's HIL: initial and target SOC 34 %, coolant 90 degC (Section 4.1)
COOLANT0_C = 90.0
AMBIENT_C = 25.0


def _f(x) -> float:
    return float(np.asarray(x, dtype=float).reshape(-1)[0])


class AnalyticSilPlant:
    """Plant over ``phevcal.control.analytic`` (for bench tests; see module doc)."""

    name = "analytic"

    def __init__(self, dt_s: float = 1.0, soc0_frac: float = SOC0_FRAC):
        from phevcal.control import analytic

        self._a = analytic
        self.veh = analytic.vehicle()
        self.dt_s = float(dt_s)
        self.soc0 = float(soc0_frac)
        self.candidates = analytic.evaluate_candidates
        self.fingerprint = sha256_json({"plant": "analytic", "eta": analytic.ETA_WILLANS,
                                        "loss": analytic.P_LOSS_KW, "elec": analytic.ETA_ELEC})
        self.reset()

    def reset(self):
        self.soc = self.soc0
        return self

    def demand_power_kw(self, speed_mps, accel_mps2) -> float:
        return _f(self._a.demand_kw(speed_mps, accel_mps2))

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None) -> dict:
        c = self._a.evaluate_candidates(self.veh, speed_mps, accel_mps2, p_bat_req_kw, self.soc)
        self.soc = self.soc + _f(c["soc_dot_per_s"]) * self.dt_s
        p_eng = _f(c["eng_power_kw"])
        return {"soc_frac": self.soc, "fuel_rate_gps": _f(c["fuel_rate_gps"]), "eng_power_kw": p_eng,
                "coolant_temp_c": COOLANT0_C, "eng_on": p_eng > 0, "mode": int(_f(c["mode"])),
                "bat_power_kw": _f(c["p_bat_kw"]), "demand_power_kw": self.demand_power_kw(speed_mps, accel_mps2),
                "mot_power_kw": 0.0, "gen_power_kw": 0.0}


class PhysicsSilPlant:
    """The nominal physics plant (``phevcal.physics.plant.PhysicsPlant``, docs/CONTRACTS.md)."""

    def __init__(self, vehicle="paper_phev", dt_s: float = 1.0, soc0_frac: float = SOC0_FRAC,
                 coolant0_c: float = COOLANT0_C, plant=None, name="physics", fingerprint=None):
        try:
            from phevcal.physics import road_load
            from phevcal.physics.plant import PhysicsPlant
            from phevcal.vehicles import load_vehicle
        except ImportError as e:
            raise PhevcalError(f"the physics plant is not available yet ({e})", channel="--plant",
                               fix="use --plant analytic until phevcal.physics.plant lands") from None
        self.veh = load_vehicle(vehicle) if plant is None else plant.veh
        self._road = road_load
        self.dt_s = float(dt_s)
        self.plant = plant if plant is not None else PhysicsPlant(self.veh, dt_s=self.dt_s)
        self.soc0, self.coolant0 = float(soc0_frac), float(coolant0_c)
        self.candidates = None
        self.name = name
        vd = self.veh.to_dict() if hasattr(self.veh, "to_dict") else str(self.veh)
        self.fingerprint = fingerprint or sha256_json({"plant": "physics", "vehicle": vd})
        self.reset()

    def reset(self):
        self.plant.reset(soc_frac=self.soc0, coolant_temp_c=self.coolant0, ambient_temp_c=AMBIENT_C)
        return self

    def demand_power_kw(self, speed_mps, accel_mps2) -> float:
        return _f(self._road.wheel_demand(self.veh, speed_mps, accel_mps2)["power_kw"])

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None) -> dict:
        out = self.plant.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req)
        r = {k: (_f(v) if np.ndim(v) <= 1 and not isinstance(v, (str, bool)) else v) for k, v in out.items()
             if np.isscalar(v) or np.ndim(v) <= 1}
        r["eng_on"] = bool(_f(out.get("eng_on", _f(out.get("eng_power_kw", 0.0)) > 0)))
        r["mode"] = int(_f(out.get("mode", 0)))
        r.setdefault("demand_power_kw", self.demand_power_kw(speed_mps, accel_mps2))
        return r


def make_plant(spec: str, dt_s: float = 1.0):
    spec = spec or "physics"
    if spec == "analytic":
        return AnalyticSilPlant(dt_s=dt_s)
    if spec == "physics":
        return PhysicsSilPlant("paper_phev", dt_s=dt_s)
    # a hybrid plant artifact
    try:
        from phevcal.plant import load_plant
    except ImportError:
        raise PhevcalError(f"plant '{spec}': hybrid plant artifacts are not available yet (phevcal.plant)",
                           channel="--plant", fix="use --plant physics or --plant analytic") from None
    hp = load_plant(spec)
    fp = getattr(hp, "sha256", None) or getattr(hp, "fingerprint", None) or sha256_json(str(Path(spec)))
    return PhysicsSilPlant(plant=hp, dt_s=dt_s, name=f"plant:{spec}", fingerprint=fp)
