"""HybridPlant: the physics plant plus its residual corrections, stepped like PhysicsPlant.

``step`` calls the physics plant, then the free-running residual models in the order of the
paper: coolant first (Eq. 15-16: ``T^c = T^cd + dT``), then fuel with the corrected coolant
among its inputs (Eq. 17-18: ``m = m^a + dm``). The corrected values replace ``coolant_temp_c``
and ``fuel_rate_gps`` in the output; the physics values stay there as
``coolant_temp_dynamic_c`` and ``fuel_rate_physics_gps``. The correction does not feed back into
the physics state (as in the paper) -- except, in a plant fitted with ``phevcal fit-residual
--coolant-heat corrected`` (manifest ``plant.coolant_heat = "corrected_fuel"``), through the heat:
the fuel correction of one step (``m - m^a``) is burnt fuel the physics lacks, and its waste heat
enters the physics' engine heat balance at the next step (``PhysicsPlant.step(heat_fuel_gps=...)``),
so the coolant is heated by the corrected fuel; ``phevcal.residual.coupled`` fits and evaluates
such a plant exactly so. Works batched: the physics plant and the residual
steppers take arrays of shape (B,).

Feature names of a residual model are names of the plant's output channels, with one alias:
``coolant_dynamic_c`` is the physics coolant temperature T^cd; ``coolant_temp_c`` seen by the
fuel model is the corrected coolant temperature; ``coolant_model_c`` is the physics coolant state
(= T^cd without a sensor lag; also in the output of a plant with residual models).

Coolant sensor: when the physics has a coolant sensor lag (``engine.thermal.coolant_sensor_tau_s``
> 0, fitted by ``phevcal calibrate``), the plant also outputs ``coolant_sensor_c`` (the physics
coolant as the sensor reads it), and T^cd -- what the coolant residual corrects, as in
``phevcal.residual.replay`` -- is that reading. The physics state itself is unchanged.
"""

from __future__ import annotations

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.residual.windows import feature_columns

COOLANT_DYNAMIC = "coolant_dynamic_c"
COOLANT_MODEL = "coolant_model_c"


class HybridPlant:
    """Same interface as PhysicsPlant: ``reset(...) -> state``, ``step(...) -> dict``, ``.state``."""

    def __init__(self, physics, residuals: dict | None = None, info: dict | None = None,
                 batch: int | None = None):
        self.physics = physics
        self.residuals = dict(residuals or {})
        self.info = info or {}
        self.batch = batch
        self.B = 1 if batch is None else int(batch)
        self._steppers = {t: m.stepper(self.B) for t, m in self.residuals.items()}
        veh = getattr(physics, "veh", None)
        self._th = veh.engine.thermal if veh is not None else None
        self._sensor = bool(self._th is not None and getattr(self._th, "coolant_sensor_tau_s", 0.0) > 0)
        self._sensed = None
        self.coolant_heat = (self.info.get("plant") or {}).get("coolant_heat", "physics")
        if self.coolant_heat not in ("physics", "corrected_fuel"):
            raise PhevcalError(f"unknown plant.coolant_heat '{self.coolant_heat}'", channel="plant.coolant_heat",
                               fix="use 'physics' or 'corrected_fuel' (written by phevcal fit-residual)")
        self._heat_fuel = None
        self.name = self.info.get("manifest", {}).get("name")
        self.version = self.info.get("manifest", {}).get("version")

    @property
    def ref(self) -> str | None:
        return f"{self.name}@{self.version}" if self.name else None

    @property
    def state(self):
        return self.physics.state

    @property
    def dt_s(self):
        return getattr(self.physics, "dt_s", None)

    def reset(self, **kwargs):
        for s in self._steppers.values():
            s.reset()
        self._heat_fuel = np.zeros(self.B) if self.coolant_heat == "corrected_fuel" and "fuel" in self.residuals else None
        st = self.physics.reset(**kwargs)
        if self._sensor:
            t0 = np.asarray(st.coolant_temp_c, float).reshape(-1).copy()
            self._sensed = t0 if self.batch is not None else t0[:1]
        return st

    def _check_features(self, out: dict):
        for t, m in self.residuals.items():
            for n in m.features:
                if n not in (COOLANT_DYNAMIC, "coolant_temp_c") and n not in out:
                    raise PhevcalError(f"the plant does not produce the residual feature '{n}'", channel=n,
                                       fix="re-fit the residual model with features the plant outputs")
        self._checked = True

    def _features(self, out: dict, names, t_dyn, t_cor):
        cols = feature_columns(out, names, t_dyn, t_cor)
        if self.batch is None:
            return np.array(cols, dtype=np.float64).reshape(1, -1)
        return np.stack(cols, axis=1).astype(np.float64, copy=False)

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None) -> dict:
        if self._heat_fuel is not None:  # last step's fuel correction heats the engine in this one
            out = self.physics.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req,
                                    heat_fuel_gps=self._heat_fuel if self.batch is not None else self._heat_fuel[0])
        else:
            out = self.physics.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req)
        if self._sensor:
            from phevcal.physics.thermal import sensor_step
            out = dict(out)
            tc = np.asarray(out["coolant_temp_c"], float).reshape(-1)
            self._sensed = sensor_step(self._th, self._sensed if self._sensed is not None else tc, tc,
                                       self.physics.dt_s)
            out["coolant_sensor_c"] = float(self._sensed[0]) if self.batch is None else self._sensed.copy()
        if not self.residuals:
            return out
        if not self._sensor:
            out = dict(out)  # (with a sensor it is a copy already)
        out[COOLANT_MODEL] = out["coolant_temp_c"]  # the physics coolant state (replay's name for it)
        if not getattr(self, "_checked", False):
            self._check_features(out)
        scalar = self.batch is None
        t_dyn = out["coolant_sensor_c"] if self._sensor else out["coolant_temp_c"]
        t_cor = t_dyn
        if "coolant" in self._steppers:
            m = self.residuals["coolant"]
            d_t = self._steppers["coolant"].step(self._features(out, m.features, t_dyn, t_dyn))
            t_cor = t_dyn + (float(d_t[0]) if scalar else d_t)
        m_a = out["fuel_rate_gps"]
        m_cor = m_a
        if "fuel" in self._steppers:
            m = self.residuals["fuel"]
            gate = out["eng_on"] if "eng_on" in out else (np.asarray(m_a) > 0)
            gate_arr = np.asarray(gate, bool).reshape(-1)
            d_m = self._steppers["fuel"].step(self._features(out, m.features, t_dyn, t_cor), gate_arr)
            if scalar:
                m_cor = max(m_a + float(d_m[0]), 0.0) if gate_arr[0] else m_a
            else:
                m_cor = np.where(gate_arr, np.maximum(m_a + d_m, 0.0), m_a)
            if self._heat_fuel is not None:
                self._heat_fuel = np.asarray(m_cor, float).reshape(-1) - np.asarray(m_a, float).reshape(-1)
        out["coolant_temp_dynamic_c"] = t_dyn
        out["fuel_rate_physics_gps"] = m_a
        out["coolant_temp_c"] = t_cor
        out["fuel_rate_gps"] = m_cor
        return out


def load_plant(ref, *, batch: int | None = None, dt_s: float | None = None,
               extra_effects=()) -> HybridPlant:
    """Load plant ``ref`` (NAME, NAME@VERSION or path) after checking its hashes; build it.

    ``batch``: number of plants stepped at once (arrays of shape (batch,)); None = scalar.
    ``extra_effects``: additional effect callables (e.g. a disturbance in a test).
    """
    from phevcal.plant.artifact import plant_vehicle, read_plant
    from phevcal.physics.declared import effects_from_list
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.residual.model import ResidualModel

    info = read_plant(ref)  # verifies every hash before reading anything else
    veh = plant_vehicle(info)
    effects = list(effects_from_list(info["effects"])) + list(extra_effects)
    step = float(dt_s if dt_s is not None else info["plant"].get("dt_s", 1.0))
    kw = {"dt_s": step, "effects": effects}
    if batch is not None:
        kw["batch"] = int(batch)
    physics = PhysicsPlant(veh, **kw)
    from pathlib import Path
    residuals = {t: ResidualModel.load(Path(info["path"]) / "residual" / t) for t in info["residual_specs"]}
    if residuals and abs(step - float(info["plant"].get("dt_s", 1.0))) > 1e-9:
        raise PhevcalError(f"the residual models were fitted at dt_s={info['plant'].get('dt_s')} s, "
                           f"not {step} s", fix="step the plant at the step it was fitted at")
    return HybridPlant(physics, residuals, info, batch=batch)
