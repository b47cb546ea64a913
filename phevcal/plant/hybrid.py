"""HybridPlant: the physics plant plus its residual corrections, stepped like PhysicsPlant.

``step`` calls the physics plant, then the free-running residual models in the order of the
paper: coolant first (Eq. 15-16: ``T^c = T^cd + dT``), then fuel with the corrected coolant
among its inputs (Eq. 17-18: ``m = m^a + dm``). The corrected values replace ``coolant_temp_c``
and ``fuel_rate_gps`` in the output; the physics values stay there as
``coolant_temp_dynamic_c`` and ``fuel_rate_physics_gps``. The correction does not feed back into
the physics state (as in the paper). Works batched: the physics plant and the residual
steppers take arrays of shape (B,).

Feature names of a residual model are names of the plant's output channels, with one alias:
``coolant_dynamic_c`` is the physics coolant temperature T^cd; ``coolant_temp_c`` seen by the
fuel model is the corrected coolant temperature.
"""

from __future__ import annotations

import numpy as np

from phevcal.errors import PhevcalError

COOLANT_DYNAMIC = "coolant_dynamic_c"


def _col(out: dict, name: str, B: int):
    v = out[name]
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (B,))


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
        return self.physics.reset(**kwargs)

    def _features(self, out: dict, names, coolant_corrected):
        cols = []
        for n in names:
            if n == COOLANT_DYNAMIC:
                cols.append(_col(out, "coolant_temp_c", self.B))
            elif n == "coolant_temp_c":
                cols.append(coolant_corrected)
            elif n in out:
                cols.append(_col(out, n, self.B))
            else:
                raise PhevcalError(f"the plant does not produce the residual feature '{n}'", channel=n,
                                   fix="re-fit the residual model with features the plant outputs")
        return np.stack(cols, axis=1)

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None) -> dict:
        out = dict(self.physics.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req))
        if not self.residuals:
            return out
        scalar = self.batch is None
        t_dyn = _col(out, "coolant_temp_c", self.B)
        t_cor = t_dyn
        if "coolant" in self._steppers:
            m = self.residuals["coolant"]
            d_t = self._steppers["coolant"].step(self._features(out, m.features, t_dyn))
            t_cor = t_dyn + d_t
        m_a = _col(out, "fuel_rate_gps", self.B)
        m_cor = m_a
        if "fuel" in self._steppers:
            m = self.residuals["fuel"]
            gate = _col(out, "eng_on", self.B).astype(bool) if "eng_on" in out else m_a > 0
            d_m = self._steppers["fuel"].step(self._features(out, m.features, t_cor), gate)
            m_cor = np.where(gate, np.maximum(m_a + d_m, 0.0), m_a)
        out["coolant_temp_dynamic_c"] = out["coolant_temp_c"]
        out["fuel_rate_physics_gps"] = out["fuel_rate_gps"]
        out["coolant_temp_c"] = float(t_cor[0]) if scalar else t_cor
        out["fuel_rate_gps"] = float(m_cor[0]) if scalar else m_cor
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
