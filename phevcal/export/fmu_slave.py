"""FMI 2.0 co-simulation slave of a phevcal plant (built into an FMU by pythonfmu).

This file is copied into the FMU as its model script; ``resources/phevcal_fmu.json`` names the
plant (``physics``, ``quasi-static``, or ``plant`` = the artifact copied into ``resources/plant``).
The FMU runs phevcal inside the host's Python: the host needs Python >= 3.11 with ``pythonfmu``
and ``phevcal`` (and its dependencies) importable (see docs/sil.md).

Per communication step [t, t + h] (h a multiple of the plant step, 1 s): the plant steps h / dt
times with the inputs held, then the outputs hold the values of the last plant step.
"""

import json
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

# (name, unit, description) -- units also appear in the model description (UnitDefinitions)
INPUTS = (
    ("speed_mps", "m/s", "vehicle speed over the step (the speed trace)"),
    ("accel_mps2", "m/s2", "vehicle acceleration over the step"),
    ("grade_rad", "rad", "road grade (road load)"),
    ("p_bat_req_kw", "kW", "powertrain command: requested battery power, + = discharge"),
)
OUTPUTS = (
    ("soc_frac", "1", "battery state of charge (0..1)"),
    ("fuel_rate_gps", "g/s", "fuel mass flow (the plant's corrected rate for a hybrid plant)"),
    ("coolant_temp_c", "degC", "engine coolant temperature"),
    ("eng_power_kw", "kW", "engine output power"),
    ("mot_power_kw", "kW", "drive motor (MG2) electrical power"),
    ("gen_power_kw", "kW", "generator (MG1) electrical power"),
    ("bat_power_kw", "kW", "battery terminal power, + = discharge"),
    ("demand_power_kw", "kW", "power demand at the wheels"),
    ("unmet_power_kw", "kW", "demand the powertrain could not meet"),
    ("eng_speed_rpm", "rpm", "engine speed"),
    ("eng_torque_nm", "N.m", "engine torque"),
    ("fuel_used_g", "g", "fuel used since the start"),
)
PARAMETERS = (
    ("soc0_frac", "1", 0.34, "initial SOC"),
    ("coolant0_c", "degC", 90.0, "initial coolant temperature"),
    ("ambient_c", "degC", 25.0, "ambient temperature"),
)
UNITS = {"m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "rad": {"rad": 1}, "kW": {"kg": 1, "m": 2, "s": -3},
         "1": {}, "g/s": {"kg": 1, "s": -1}, "degC": {"K": 1}, "rpm": {"rad": 1, "s": -1}, "N.m": {"kg": 1, "m": 2, "s": -2},
         "g": {"kg": 1}}
UNIT_FACTOR = {"kW": 1000.0, "g/s": 1e-3, "g": 1e-3, "rpm": 0.10471975511965977}
UNIT_OFFSET = {"degC": 273.15}


def _scalar(x) -> float:
    import numpy as np

    return float(np.asarray(x, dtype=float).reshape(-1)[0])


class PhevcalPlant(Fmi2Slave):
    author = "phevcal"
    description = "phevcal plant (physics + declared effects + residual models) as FMI 2.0 co-simulation"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, _, _ in INPUTS:
            setattr(self, name, 0.0)
        for name, _, _ in OUTPUTS:
            setattr(self, name, 0.0)
        for name, _, start, _ in PARAMETERS:
            setattr(self, name, start)
        self.mode_req = -1
        self.mode = 0
        self.eng_on = False
        self._units = {}
        for name, unit, desc in INPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=desc, start=0.0))
            self._units[name] = unit
        self.register_variable(Integer("mode_req", causality=Fmi2Causality.input, start=-1,
                                       variability=Fmi2Variability.discrete,
                                       description="mode request: -1 plant chooses, 0 ev, 1 series, 2 parallel, 3 split"))
        for name, unit, desc in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output, description=desc))
            self._units[name] = unit
        self.register_variable(Integer("mode", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                       description="mode of the last step"))
        for name, unit, start, desc in PARAMETERS:
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable,
                                        description=desc, start=start))
            self._units[name] = unit
        self._plant = None

    # units in the model description (pythonfmu's Real has no unit attribute)
    def to_xml(self, model_options=dict()):
        from xml.etree.ElementTree import Element, SubElement

        root = super().to_xml(model_options)
        ud = Element("UnitDefinitions")
        for u, base in UNITS.items():
            e = SubElement(ud, "Unit", {"name": u})
            attrs = {k: str(v) for k, v in base.items()}
            if u in UNIT_FACTOR:
                attrs["factor"] = repr(UNIT_FACTOR[u])
            if u in UNIT_OFFSET:
                attrs["offset"] = repr(UNIT_OFFSET[u])
            SubElement(e, "BaseUnit", attrs)
        kids = list(root)
        pos = next((i + 1 for i, k in enumerate(kids) if k.tag == "CoSimulation"), 0)
        root.insert(pos, ud)
        for sv in root.iter("ScalarVariable"):
            u = self._units.get(sv.get("name"))
            r = sv.find("Real")
            if u is not None and r is not None:
                r.set("unit", u)
        return root

    def _config(self):
        with open(os.path.join(self.resources, "phevcal_fmu.json")) as f:
            return json.load(f)

    def exit_initialization_mode(self):
        cfg = self._config()
        from phevcal.evaluate.plants import load_plant

        ref = os.path.join(self.resources, "plant") if cfg["plant"] == "artifact" else cfg["plant"]
        h = load_plant(ref)
        self._plant = h.make(float(cfg.get("dt_s", 1.0)))
        self._dt = float(cfg.get("dt_s", 1.0))
        self._plant.reset(soc_frac=self.soc0_frac, coolant_temp_c=self.coolant0_c, ambient_temp_c=self.ambient_c)
        self.soc_frac, self.coolant_temp_c, self.fuel_used_g = self.soc0_frac, self.coolant0_c, 0.0

    def do_step(self, current_time, step_size):
        n = max(1, int(round(step_size / self._dt)))
        for _ in range(n):
            kw = {}
            if self.grade_rad:
                kw["grade_rad"] = self.grade_rad
            out = self._plant.step(self.speed_mps, self.accel_mps2, self.p_bat_req_kw,
                                   None if self.mode_req < 0 else int(self.mode_req), **kw)
            for name, _, _ in OUTPUTS:
                if name in out and name != "fuel_used_g":
                    setattr(self, name, _scalar(out[name]))
            self.mode = int(_scalar(out.get("mode", 0)))
            self.fuel_used_g += _scalar(out["fuel_rate_gps"]) * self._dt
        return True
