"""The averaged fuel model of Eq. (11): ṁ^a = (ṁ^d + ṁ^q) / 2 (the physics part the residual corrects)."""

from __future__ import annotations

import numpy as np


def averaged(m_d_gps, m_q_gps):
    """ṁ^a (g/s) from the dynamic (Eq. 2) and the quasi-static (map) fuel rates."""
    return 0.5 * (np.asarray(m_d_gps, float) + np.asarray(m_q_gps, float))


def litres_per_100km(fuel_g, distance_km, density_gpl):
    return 100.0 * fuel_g / density_gpl / distance_km if distance_km > 0 else float("nan")
