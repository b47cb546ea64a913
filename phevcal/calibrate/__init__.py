"""Calibration of the physical parameters to the logs (Section 2.2: c1-c3, s1-s4 by regression)."""

from phevcal.calibrate.core import GROUPS, apply_calibration, calibrate, get_path, set_path

__all__ = ["GROUPS", "apply_calibration", "calibrate", "get_path", "set_path"]
