"""Load a vehicle parameter file and its maps into :class:`VehicleParams`."""

from __future__ import annotations

import copy
import csv
import functools
import tomllib
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from phevcal.errors import PhevcalError
from phevcal.physics.battery import BatteryModel
from phevcal.physics.engine_map import EngineMap
from phevcal.physics.machines import MachineMap
from phevcal.vehicles.params import VehicleSpec

HERE = Path(__file__).resolve().parent
MAP_FILES = {
    "engine_fuel_map": ("speed_rpm", "torque_nm", "fuel_rate_gps"),
    "engine_torque_curve": ("speed_rpm", "max_torque_nm", "closed_throttle_torque_nm"),
    "mg1_loss_map": ("speed_rpm", "torque_nm", "efficiency_frac", "loss_kw"),
    "mg1_torque_curve": ("speed_rpm", "max_torque_nm"),
    "mg2_loss_map": ("speed_rpm", "torque_nm", "efficiency_frac", "loss_kw"),
    "mg2_torque_curve": ("speed_rpm", "max_torque_nm"),
    "battery_ocv_r": ("soc_frac", "ocv_v", "r_dis_ohm", "r_chg_ohm"),
}


def list_vehicles() -> list[str]:
    return sorted(p.stem for p in HERE.glob("*.toml"))


def _read_map(path: Path, columns) -> dict[str, list[float]]:
    if not path.exists():
        raise PhevcalError("map file missing", file=path,
                           fix="run `python -m phevcal.vehicles.build_maps` or point maps_dir to the maps")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    for c in columns:
        if c not in header:
            raise PhevcalError(f"missing column '{c}'", file=path, channel=c, fix=f"map needs columns {columns}")
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    if not np.all(np.isfinite(data)):
        raise PhevcalError("non-finite value in map", file=path, fix="regenerate the map")
    return {c: data[:, header.index(c)].tolist() for c in columns}


def _grid(m: dict, value: str):
    s = np.unique(m["speed_rpm"])
    t = np.unique(m["torque_nm"])
    z = np.asarray(m[value], float).reshape(s.size, t.size)
    return s, t, z


class VehicleParams:
    """Validated parameters + the component maps (EngineMap, MachineMap x2, BatteryModel)."""

    def __init__(self, spec: VehicleSpec, maps: dict[str, dict[str, list[float]]], source_file: str | None = None):
        self.spec = spec
        self.maps = maps
        self.source_file = source_file
        self._build()

    # convenient flat access (contract names)
    def __getattr__(self, item):
        if item in ("spec", "maps"):
            raise AttributeError(item)
        for section in ("vehicle",):
            sec = getattr(self.spec, section)
            if item in type(sec).model_fields:
                return getattr(sec, item)
        if item in type(self.spec).model_fields:
            return getattr(self.spec, item)
        raise AttributeError(item)

    def _build(self):
        sp = self.spec
        e = sp.engine
        s, t, z = _grid(self.maps["engine_fuel_map"], "fuel_rate_gps")
        z = z * e.fuel_map_scale  # the unit's map: the data-sheet map times the calibrated scale (1.0 nominal)
        tc = self.maps["engine_torque_curve"]
        self.engine_map = EngineMap(s, t, z, tc["speed_rpm"], tc["max_torque_nm"], tc["closed_throttle_torque_nm"],
                                    idle_speed_rpm=e.idle_speed_rpm, min_speed_rpm=e.min_speed_rpm,
                                    max_speed_rpm=e.max_speed_rpm, max_power_kw=e.max_power_kw,
                                    lhv_kj_per_g=e.mvm.lhv_kj_per_g, ool_power_step_kw=e.ool_power_step_kw)
        for key, attr in (("mg1", "gen_map"), ("mg2", "mot_map")):
            s, t, z = _grid(self.maps[f"{key}_loss_map"], "loss_kw")
            env = self.maps[f"{key}_torque_curve"]
            r = getattr(sp, key)
            setattr(self, attr, MachineMap(key, s, t, z, env["speed_rpm"], env["max_torque_nm"],
                                           max_speed_rpm=r.max_speed_rpm, max_power_kw=r.max_power_kw,
                                           max_torque_nm=r.max_torque_nm))
        b = self.maps["battery_ocv_r"]
        bp = sp.battery
        self.battery = BatteryModel(np.asarray(b["soc_frac"]), np.asarray(b["ocv_v"]), np.asarray(b["r_dis_ohm"]),
                                    np.asarray(b["r_chg_ohm"]), bp.capacity_ah, bp.nominal_voltage_v,
                                    bp.cells_in_series, bp.soc_min_frac, bp.soc_max_frac, bp.max_discharge_kw,
                                    bp.max_charge_kw)
        d = sp.driveline
        # derived driveline constants (Eq. 1, see phevcal/physics/powertrain.py)
        self.mot_ratio = d.r_f * d.r_e                       # MG2 -> wheel
        self.ring_ratio = d.r_f * d.r_p                      # ring -> wheel
        self.eng_par_ratio = d.r_f * d.r_p * d.r_pg / (1 + d.r_pg)  # engine -> wheel (parallel, split torque)

    # sections
    @property
    def road(self):
        return self.spec.road

    @property
    def driveline(self):
        return self.spec.driveline

    @property
    def engine(self):
        return self.spec.engine

    @property
    def ecu(self):
        return self.spec.ecu

    def to_dict(self) -> dict:
        """Plain data (JSON/TOML-able): the spec and the map tables."""
        return {"spec": self.spec.model_dump(), "maps": copy.deepcopy(self.maps)}

    @classmethod
    def from_dict(cls, d: dict, *, file=None) -> "VehicleParams":
        spec = _validate(d["spec"], file or "<dict>")
        maps = d.get("maps") or _load_maps(HERE / spec.maps_dir)
        return cls(spec, maps, source_file=file)

    def with_updates(self, updates: dict[str, float]) -> "VehicleParams":
        """A copy with dotted-path parameter changes, e.g. {"engine.thermal.mass_kg": 100.0}; validated."""
        d = self.spec.model_dump()
        for path, value in updates.items():
            node = d
            keys = path.split(".")
            for k in keys[:-1]:
                if k not in node or not isinstance(node[k], dict):
                    raise PhevcalError(f"unknown parameter section '{k}'", channel=path, fix="check the dotted path")
                node = node[k]
            if keys[-1] not in node:
                raise PhevcalError("unknown parameter", channel=path, fix="check the dotted path")
            node[keys[-1]] = value
        return VehicleParams(_validate(d, self.source_file or "<updates>"), self.maps, self.source_file)

    def __repr__(self):
        return f"VehicleParams({self.spec.name!r}, mass_kg={self.spec.vehicle.mass_kg})"


def _validate(raw: dict, file) -> VehicleSpec:
    try:
        return VehicleSpec.model_validate(raw)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "<file>"
        typ = err.get("type", "")
        if typ == "missing":
            msg, fix = "required field is missing", f"add '{loc}' (see phevcal/vehicles/paper_phev.toml)"
        elif typ == "extra_forbidden":
            msg, fix = "unknown field", f"remove '{loc}' or fix its spelling"
        else:
            msg = f"{err['msg']} (got {err.get('input')!r})"
            fix = f"set '{loc}' to a valid value"
        more = f" [+{len(e.errors()) - 1} more]" if len(e.errors()) > 1 else ""
        raise PhevcalError(msg + more, file=file, channel=loc, fix=fix) from None


@functools.lru_cache(maxsize=8)
def _load_maps_cached(maps_dir: str) -> tuple:
    d = Path(maps_dir)
    return tuple((k, _read_map(d / f"{k}.csv", cols)) for k, cols in MAP_FILES.items())


def _load_maps(maps_dir: Path) -> dict:
    return copy.deepcopy(dict(_load_maps_cached(str(maps_dir.resolve()))))


def load_vehicle(name_or_path: str | Path = "paper_phev") -> VehicleParams:
    """A built-in vehicle by name (see :func:`list_vehicles`) or a TOML parameter file."""
    p = Path(name_or_path)
    if not str(name_or_path).endswith(".toml"):
        if str(name_or_path) not in list_vehicles():
            raise PhevcalError(f"unknown vehicle '{name_or_path}'",
                               fix=f"use one of {list_vehicles()} or a path to a .toml parameter file")
        p = HERE / f"{name_or_path}.toml"
    if not p.exists():
        raise PhevcalError("parameter file not found", file=p, fix="pass an existing .toml file")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML ({e})", file=p, fix="fix the TOML syntax") from None
    spec = _validate(raw, p)
    maps_dir = (p.parent / spec.maps_dir)
    if not maps_dir.is_dir():
        maps_dir = HERE / spec.maps_dir
    return VehicleParams(spec, _load_maps(maps_dir), source_file=str(p))
