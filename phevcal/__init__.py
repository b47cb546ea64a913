"""phevcal: calibration toolchain and energy-management workbench for PHEVs."""

__version__ = "0.1.0"
