"""Vehicle parameter sets as data (TOML + map CSVs), validated on load.

>>> from phevcal.vehicles import load_vehicle
>>> veh = load_vehicle("paper_phev")          # or a path to a TOML file
>>> veh.mass_kg, veh.road.crr, veh.engine_map.peak_efficiency

See phevcal/vehicles/README.md for the sources and the ADVISOR notice.
"""

from phevcal.vehicles.vehicle import VehicleParams, list_vehicles, load_vehicle

__all__ = ["VehicleParams", "load_vehicle", "list_vehicles"]
