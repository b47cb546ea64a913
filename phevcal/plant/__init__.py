"""The versioned hybrid plant: physics parameters + declared effects + residual models.

``load_plant(ref, batch=None) -> HybridPlant`` (reset/step like PhysicsPlant, corrected
``fuel_rate_gps`` and ``coolant_temp_c``, residual models free-running) and
``save_plant(name, vehicle, ...)``; see :mod:`phevcal.plant.artifact` for the layout.
"""

from phevcal.plant.artifact import list_plants, read_plant, save_plant, verify_plant
from phevcal.plant.hybrid import HybridPlant, load_plant

__all__ = ["HybridPlant", "list_plants", "load_plant", "read_plant", "save_plant", "verify_plant"]
