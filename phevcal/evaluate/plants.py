"""Adapter: a ``--plant`` reference -> the vehicle parameters, a plant factory and the plant's identity.

Accepted references:

* ``physics`` -- the nominal physics-only plant (phevcal.physics.plant.PhysicsPlant) of
  ``phevcal/vehicles/paper_phev.toml`` (``physics:<vehicle or TOML path>`` for another vehicle);
* ``quasi-static`` -- the quasi-static representation (map fuel, warm coolant) of the same vehicle,
  DP's own model; fast, for experiments;
* a plant artifact ``NAME``, ``NAME@VERSION`` or path (phevcal.plant, the residual room's hybrid
  plant), loaded through ``phevcal.plant``'s load API.

The identity (``ref``, ``sha256``) is what an agent's lineage records; evaluation refuses an agent
whose plant identity differs from the plant it is evaluated on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_json


@dataclass
class PlantHandle:
    ref: str
    kind: str                     # physics | quasi-static | artifact
    veh: Any
    factory: Callable[[float], Any]
    sha256: str
    meta: dict = field(default_factory=dict)
    candidates: Callable | None = None     # quasi-static kernel; None = phevcal.physics.quasi_static
    demand_fn: Callable | None = None      # (speed, accel) -> wheel demand kW; None = physics road load
    soc_dot: Callable | None = None        # (p_bat_kw, soc_frac) -> 1/s; None = phevcal.physics.battery (Eq. 21)
    power_feasible: Callable | None = None  # (p_bat_kw, soc_frac) -> bool; None = phevcal.physics.battery

    def cycle_candidates(self, speed_mps, accel_mps2, *, p_bat_grid_kw=None, soc_nominal_frac=0.34, dt_s=1.0):
        from phevcal.control.ecms import CycleCandidates
        return CycleCandidates(self.veh, speed_mps, accel_mps2, p_bat_grid_kw=p_bat_grid_kw,
                               soc_nominal_frac=soc_nominal_frac, candidates=self.candidates, soc_dot=self.soc_dot,
                               power_feasible=self.power_feasible, dt_s=dt_s)

    def make(self, dt_s: float = 1.0, batch: int | None = None):
        return self.factory(dt_s) if batch is None else self.factory(dt_s, batch=batch)

    def identity(self) -> dict:
        return {"ref": self.ref, "kind": self.kind, "sha256": self.sha256, **self.meta}


def _veh_dict(veh) -> dict:
    try:
        return veh.to_dict()
    except AttributeError:
        return {"repr": repr(veh)}


def load_plant(ref: str) -> PlantHandle:
    ref = (ref or "").strip()
    if ref in ("physics", "quasi-static") or ref.startswith(("physics:", "quasi-static:")):
        kind, _, vname = ref.partition(":")
        from phevcal.vehicles import load_vehicle
        veh = load_vehicle(vname or "paper_phev")
        sha = sha256_json({"kind": kind, "vehicle": _veh_dict(veh)})
        if kind == "physics":
            from phevcal.physics.plant import PhysicsPlant

            def factory(dt_s=1.0, batch=None):
                return PhysicsPlant(veh, dt_s=dt_s) if batch is None else PhysicsPlant(veh, dt_s=dt_s, batch=batch)
        else:
            from phevcal.evaluate.rollout import QuasiStaticPlant

            def factory(dt_s=1.0, batch=None):
                return QuasiStaticPlant(veh, dt_s)
        return PlantHandle(ref, kind, veh, factory, sha, {"vehicle": vname or "paper_phev"})
    try:
        from phevcal.plant import load_plant as load_hybrid
        from phevcal.plant import read_plant
    except ImportError:  # pragma: no cover - the plant room always ships these
        raise PhevcalError(f"plant '{ref}' is not 'physics' or 'quasi-static', and plant artifacts cannot be "
                           "loaded (phevcal.plant is missing)", channel="--plant",
                           fix="use --plant physics") from None
    from phevcal.vehicles import VehicleParams
    info = read_plant(ref)              # resolves and verifies every hash; PhevcalError on a bad plant
    veh = VehicleParams.from_dict(info["vehicle"])
    man = info["manifest"]
    sha = man.get("content_hash") or sha256_json(man.get("files"))

    def factory(dt_s=1.0, batch=None):
        return load_hybrid(info["path"], dt_s=dt_s, batch=batch)
    return PlantHandle(ref, "artifact", veh, factory, sha,
                       {"name": man.get("name"), "version": man.get("version"), "path": info["path"]})
