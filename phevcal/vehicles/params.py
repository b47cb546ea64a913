"""Vehicle parameter models (pydantic): every field with its unit in the name and a valid range.

A parameter file that misses a field, has an unknown one, or a value out of range gives one
PhevcalError naming the file, the field and the fix (see :func:`phevcal.vehicles.load_vehicle`).
"""

from __future__ import annotations

import operator
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

_OPS = {"<": operator.lt, "<=": operator.le}


class _M(BaseModel):
    """A section of the parameter file. ``_order`` lists ordering rules between its fields as
    ``(chain, why)``: ``chain`` like ``"a < b"`` or ``"a <= b < c"``; one validator checks them all."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    _order: ClassVar[tuple[tuple[str, str], ...]] = ()

    @model_validator(mode="after")
    def _check_order(self):
        for chain, why in self._order:
            tok = chain.split()
            for i in range(0, len(tok) - 2, 2):
                if not _OPS[tok[i + 1]](getattr(self, tok[i]), getattr(self, tok[i + 2])):
                    raise ValueError(f"need {chain}{' ' + why if why else ''}")
        return self


class VehicleBody(_M):
    mass_kg: float = Field(gt=300, lt=10000)
    inertia_mass_factor: float = Field(ge=1.0, le=1.3)
    wheel_radius_m: float = Field(gt=0.15, lt=0.8)
    aux_load_kw: float = Field(ge=0, le=10)


class Road(_M):
    crr: float = Field(ge=0, le=0.05)
    cd: float = Field(gt=0, le=1.5)
    frontal_area_m2: float = Field(gt=0.5, le=10)
    air_density_kgpm3: float = Field(gt=0.5, le=1.6)
    gravity_mps2: float = Field(gt=9.7, lt=9.9)
    standstill_speed_mps: float = Field(ge=0, le=1)


class Driveline(_M):
    r_f: float = Field(gt=1, le=8)
    r_e: float = Field(gt=0.2, le=10)
    r_pg: float = Field(gt=1, le=5)
    r_p: float = Field(gt=0.2, le=5)
    gear_efficiency_frac: float = Field(gt=0.5, le=1)
    regen_fraction_max: float = Field(ge=0, le=1)


class EngineMVM(_M):
    stoich_afr: float = Field(gt=10, lt=20)
    lhv_kj_per_g: float = Field(gt=30, lt=60)
    fuel_density_gpl: float = Field(gt=600, lt=900)
    mu: float = Field(ge=0, le=2)
    xi: float = Field(gt=0, le=5)
    coolant_target_c: float = Field(gt=50, lt=120)
    coolant_cold_ref_c: float = Field(gt=-40, lt=50)
    throttle_cd: float = Field(gt=0, le=1)
    throttle_diameter_mm: float = Field(gt=10, lt=150)
    throttle_closed_deg: float = Field(ge=0, lt=20)
    gamma: float = Field(gt=1, lt=1.7)
    gas_constant_jpkgk: float = Field(gt=200, lt=400)
    ambient_press_kpa: float = Field(gt=50, lt=120)
    intake_volume_l: float = Field(gt=0.1, lt=30)
    c1: float = Field(gt=0)
    c2: float = Field(gt=0)
    c3: float = Field(ge=0, lt=50)
    exhaust_press_ratio: float = Field(gt=1, lt=3)
    s1: float
    s2: float
    s3: float
    s4: float
    egr_max_frac: float = Field(ge=0, lt=0.5)
    egr_flow_coeff_gps_per_kpa: float = Field(ge=0)
    egr_enable_coolant_c: float
    lambda_enrich: float = Field(gt=0.6, le=1)
    lambda_enrich_load_frac: float = Field(gt=0.5, lt=1)

    _order = (("coolant_cold_ref_c < coolant_target_c", "(Eq. 2 divides by their difference)"),)


class EngineThermal(_M):
    mass_kg: float = Field(gt=1, lt=1000)
    cp_kj_per_kgk: float = Field(gt=0.1, lt=5)
    exhaust_heat_frac: float = Field(ge=0, lt=1)
    radiator_ua_kw_per_k: float = Field(ge=0, lt=20)
    thermostat_open_c: float = Field(gt=40, lt=120)
    thermostat_full_c: float = Field(gt=40, lt=130)
    convection_ua_kw_per_k: float = Field(ge=0, lt=2)
    cabin_setpoint_c: float
    cabin_heater_kw_per_k: float = Field(ge=0, lt=5)
    cabin_heater_max_kw: float = Field(ge=0, lt=20)
    cabin_heater_min_coolant_c: float
    cabin_heater_full_coolant_c: float
    oil_heat_capacity_kj_per_k: float = Field(gt=0)
    oil_coolant_ua_kw_per_k: float = Field(ge=0)
    oil_friction_heat_frac: float = Field(ge=0, lt=0.5)
    oil_ambient_ua_kw_per_k: float = Field(ge=0)
    intake_heating_frac: float = Field(ge=0, lt=1)
    exhaust_temp_idle_c: float = Field(gt=50, lt=1000)
    exhaust_temp_full_c: float = Field(gt=100, lt=1100)
    exhaust_temp_tau_s: float = Field(gt=0)
    exhaust_cooldown_tau_s: float = Field(gt=0)
    egr_cooler_effectiveness: float = Field(ge=0, le=1)
    coolant_sensor_tau_s: float = Field(ge=0, lt=120)

    _order = (("thermostat_open_c < thermostat_full_c", ""),
              ("cabin_heater_min_coolant_c < cabin_heater_full_coolant_c", ""))


class Engine(_M):
    max_power_kw: float = Field(gt=1, lt=1000)
    max_torque_nm: float = Field(gt=10, lt=2000)
    max_speed_rpm: float = Field(gt=1000, lt=12000)
    min_speed_rpm: float = Field(gt=300, lt=5000)
    idle_speed_rpm: float = Field(gt=300, lt=3000)
    displacement_l: float = Field(gt=0.2, lt=10)
    inertia_kgm2: float = Field(gt=0, lt=5)
    start_energy_kj: float = Field(ge=0, lt=100)
    ool_power_step_kw: float = Field(gt=0.01, le=5)
    fuel_map_scale: float = Field(gt=0.3, lt=3.0)
    mvm: EngineMVM
    thermal: EngineThermal

    _order = (("idle_speed_rpm <= min_speed_rpm < max_speed_rpm", ""),)


class ECU(_M):
    spark_adv_base_deg: float
    spark_adv_part_load_deg: float
    spark_cold_retard_deg: float
    inj_timing_base_deg: float
    inj_timing_per_krpm_deg: float
    valve_timing_max_deg: float
    oil_press_idle_kpa: float = Field(ge=0)
    oil_press_per_krpm_kpa: float = Field(ge=0)


class Machine(_M):
    max_power_kw: float = Field(gt=1, lt=1000)
    max_torque_nm: float = Field(gt=1, lt=2000)
    max_speed_rpm: float = Field(gt=500, lt=30000)


class BatteryParams(_M):
    capacity_ah: float = Field(gt=1, lt=1000)
    nominal_voltage_v: float = Field(gt=12, lt=1500)
    cells_in_series: int = Field(ge=1, le=1000)
    soc_min_frac: float = Field(ge=0, lt=1)
    soc_max_frac: float = Field(gt=0, le=1)
    max_discharge_kw: float = Field(gt=0, lt=2000)
    max_charge_kw: float = Field(gt=0, lt=2000)

    _order = (("soc_min_frac < soc_max_frac", ""),)


class VehicleSpec(_M):
    """The parameter file (TOML) as a validated model."""

    name: str
    description: str = ""
    source: str = ""
    maps_dir: str
    vehicle: VehicleBody
    road: Road
    driveline: Driveline
    engine: Engine
    ecu: ECU
    mg1: Machine
    mg2: Machine
    battery: BatteryParams
