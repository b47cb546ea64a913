"""Error metrics of Table 2: MAE, MSE and MRE.

MRE is ``sum|error| / sum|measured|`` (not the mean of per-sample relative errors), because a
PHEV's fuel rate is zero for long stretches and a per-sample ratio would divide by zero.
"""

from __future__ import annotations

import numpy as np


def mae(measured, predicted) -> float:
    e = np.asarray(predicted, float) - np.asarray(measured, float)
    return float(np.mean(np.abs(e))) if e.size else float("nan")


def mse(measured, predicted) -> float:
    e = np.asarray(predicted, float) - np.asarray(measured, float)
    return float(np.mean(e * e)) if e.size else float("nan")


def mre(measured, predicted) -> float:
    m = np.asarray(measured, float)
    e = np.asarray(predicted, float) - m
    den = float(np.sum(np.abs(m)))
    return float(np.sum(np.abs(e)) / den) if den > 0 else float("nan")


def all_metrics(measured, predicted) -> dict:
    return {"mae": mae(measured, predicted), "mse": mse(measured, predicted),
            "mre": mre(measured, predicted)}
