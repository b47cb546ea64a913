"""The vehicle side of the SIL bench: the plant, its road-load demand and its powertrain controller.

``make_plant(spec)`` accepts what ``phevcal evaluate --plant`` accepts (through
``phevcal.evaluate.plants.load_plant``, so that SIL and the offline evaluation run the *same* plant
with the same identity):

``physics``        the nominal ``PhysicsPlant`` of ``phevcal/vehicles/paper_phev.toml``
``quasi-static``   the quasi-static model of the same vehicle (map fuel, warm coolant; fast)
``NAME[@VERSION]`` or a path: a hybrid plant artifact (physics + declared effects + residual models)

plus ``analytic``: the small analytic powertrain of ``phevcal.control.analytic`` (Willans engine,
constant electric efficiency, loss-free battery) -- for fast tests of the bench itself; it is not a
model of the paper's vehicle.

The plant process also runs the vehicle's powertrain controller: the ECMS core that turns an
equivalence factor into the power split, and the engine-power -> battery-power conversion of
conventional RL, both over the known route's candidates (``CycleCandidates``), exactly as the
offline evaluation and the RL environments do.
"""

from __future__ import annotations

import numpy as np

from phevcal.hashing import sha256_json

SOC0_FRAC = 0.34  # the paper's HIL: initial and target SOC 34 %, coolant 90 degC (Section 4.1)
COOLANT0_C = 90.0
AMBIENT_C = 25.0


def _f(x) -> float:
    return float(np.asarray(x, dtype=float).reshape(-1)[0])


def analytic_handle():
    """A PlantHandle over phevcal.control.analytic (bench tests only)."""
    from phevcal.control import analytic
    from phevcal.evaluate.plants import PlantHandle
    from phevcal.evaluate.rollout import QuasiStaticPlant

    veh = analytic.vehicle()

    def factory(dt_s=1.0):
        return QuasiStaticPlant(veh, dt_s, candidates=analytic.evaluate_candidates)

    sha = sha256_json({"plant": "analytic", "eta": analytic.ETA_WILLANS, "loss": analytic.P_LOSS_KW,
                       "elec": analytic.ETA_ELEC})
    return PlantHandle("analytic", "analytic", veh, factory, sha, {}, candidates=analytic.evaluate_candidates,
                       demand_fn=analytic.demand_kw, soc_dot=analytic.soc_dot_per_s,
                       power_feasible=lambda p, s: np.logical_and(np.abs(np.asarray(p, float)) <= analytic.P_BAT_MAX_KW
                                                                  + 1e-9, np.isfinite(np.asarray(s, float))))


def plant_handle(spec: str):
    if spec == "analytic":
        return analytic_handle()
    from phevcal.evaluate.plants import load_plant

    return load_plant(spec or "physics")


class SilPlant:
    """One plant for the bench: ``reset``, ``prepare(v, a)`` (the route), ``step``, ``resolve``."""

    def __init__(self, handle, dt_s: float = 1.0, soc0_frac=SOC0_FRAC, coolant0_c=COOLANT0_C, ambient_c=AMBIENT_C):
        self.handle = handle
        self.veh = handle.veh
        self.dt_s = float(dt_s)
        self.plant = handle.make(self.dt_s)
        self.name = handle.ref
        self.fingerprint = handle.sha256
        self.candidates = handle.candidates
        self.soc0, self.coolant0, self.ambient = float(soc0_frac), float(coolant0_c), float(ambient_c)
        if handle.demand_fn is not None:
            self._demand = handle.demand_fn
        else:
            from phevcal.evaluate.rollout import default_demand_fn

            self._demand = default_demand_fn(self.veh)
        self.cc = None

    def demand_kw(self, speed_mps, accel_mps2) -> np.ndarray:
        return np.asarray(self._demand(np.asarray(speed_mps, float), np.asarray(accel_mps2, float)), float)

    def prepare(self, speed_mps, accel_mps2):
        """The known route: ECMS candidates of every step (as evaluate and the envs use them)."""
        from phevcal.control.ecms import battery_power_grid_kw

        self.cc = self.handle.cycle_candidates(speed_mps, accel_mps2, p_bat_grid_kw=battery_power_grid_kw(self.veh),
                                               soc_nominal_frac=self.soc0, dt_s=self.dt_s)
        return self.cc

    def warm_up(self, speed_mps, accel_mps2, n: int = 3):
        """Step a scratch copy of the plant a few times (compiles any JIT kernels before timing starts)."""
        scratch = self.handle.make(self.dt_s)
        scratch.reset(soc_frac=self.soc0, coolant_temp_c=self.coolant0, ambient_temp_c=self.ambient)
        for k in range(min(n, len(speed_mps))):
            scratch.step(speed_mps[k], accel_mps2[k], 0.0, None)
        if self.cc is not None:
            self.cc.split(0, self.soc0, 1.0)

    def reset(self):
        self.plant.reset(soc_frac=self.soc0, coolant_temp_c=self.coolant0, ambient_temp_c=self.ambient)
        return self

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None) -> dict:
        out = self.plant.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req)
        r = {}
        for k, v in out.items():
            if isinstance(v, (bool, np.bool_)):
                r[k] = bool(v)
            elif np.ndim(v) <= 1 and np.size(v) >= 1 and np.asarray(v).dtype.kind in "biuf":
                r[k] = _f(v)
        r["eng_on"] = bool(r.get("eng_on", r.get("eng_power_kw", 0.0) > 0))
        r["mode"] = int(r.get("mode", 0))
        return r

    def resolve(self, k: int, kind: int, value: float, mode_req, soc_frac):
        """A command -> the plant input (p_bat_req_kw, mode_req), by the vehicle's powertrain controller."""
        from phevcal.sil.dbc import CMD_BAT_PWR, CMD_ENG_PWR, CMD_EF

        if kind == CMD_BAT_PWR:
            return float(value), mode_req
        if self.cc is None:
            raise RuntimeError("call prepare(v, a) first")
        if kind == CMD_EF:
            o = self.cc.split(k, soc_frac, value)
        elif kind == CMD_ENG_PWR:
            o = self.cc.nearest_engine_power(k, soc_frac, value)
        else:
            raise ValueError(kind)
        return _f(o["p_bat_req_kw"]), (int(_f(o["mode"])) if mode_req is None else mode_req)


def make_plant(spec: str, dt_s: float = 1.0) -> SilPlant:
    return SilPlant(plant_handle(spec), dt_s=dt_s)
