"""Drive cycles as package data, and a loader for user CSV traces.

>>> from phevcal.cycles import load_cycle, list_cycles
>>> cyc = load_cycle("wltc")      # or "nedc", "udds", "hwfet", "us06", "ftp75", or a CSV path
>>> cyc.distance_km, cyc.duration_s

Built-in traces are 1 Hz ``time_s,speed_mps`` files in ``phevcal/cycles/data`` (sources in its
README). FTP-75 is built from UDDS: the full UDDS (0..1369 s), a 600 s engine-off soak at
standstill, then the first 505 s of UDDS again (the hot-start phase).
"""

from phevcal.cycles.loader import BUILTIN_CYCLES, Cycle, list_cycles, load_cycle

__all__ = ["Cycle", "load_cycle", "list_cycles", "BUILTIN_CYCLES"]
