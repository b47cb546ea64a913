"""Residual data per target and its structure summary.

A :class:`TargetData` holds, for one target, one frame per test at the plant step with the
effect-state signals (columns named as in docs/CONTRACTS.md, event clocks included), the
residual to explain in the effect's unit (``residual``), the rows the effect can act on
(``mask``), and the error quantity (``measured`` / ``predicted`` in ``error_unit``) that the
before/after table reports.

Targets and the unit in which their residual is expressed:

=========== ================= ================================================================
target      effect key        residual
=========== ================= ================================================================
fuel        fuel_rate_gps     measured − physics fuel rate, g/s (engine-on rows)
coolant     coolant_heat_kw   heat flow the physics misses: C_th·(T_meas,k+1 − T_model,k+1)/dt
                              with the model stepped from the measured temperature, kW
electrical  elec_load_kw      measured − physics battery power, kW
=========== ================= ================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phevcal.errors import PhevcalError

TARGETS = {
    "fuel": {"effect_key": "fuel_rate_gps", "unit": "g/s"},
    "coolant": {"effect_key": "coolant_heat_kw", "unit": "kW"},
    "electrical": {"effect_key": "elec_load_kw", "unit": "kW"},
}


@dataclass
class TargetData:
    target: str
    frames: dict                      # test id -> DataFrame (signals, residual, mask, measured, predicted)
    dt_s: float = 1.0
    exclude: tuple = ()               # signals that carry the target's own measurement (leak)
    error_unit: str = ""
    fit_tests: list = field(default_factory=list)
    heldout_tests: list = field(default_factory=list)
    model_outputs: tuple = ()         # the physics' own value of the target among the signals
    no_rate: tuple = ()               # signals whose rate is the target's own measurement (leak)
    smooth_w: int = 1                 # the residual is a centred moving average over this many steps;
                                      # every basis is smoothed the same way (see ``smooth``)
    sensor_tau_s: float = 0.0         # the residual is seen through a first-order sensor of this time
                                      # constant (the coolant sensor): every basis is lagged the same way

    def __post_init__(self):
        if self.target not in TARGETS:
            raise PhevcalError(f"unknown diagnosis target '{self.target}'", fix=f"use one of {list(TARGETS)}")
        if not self.frames:
            raise PhevcalError(f"no tests for target '{self.target}'", fix="give a dataset with at least two tests")
        for tid, f in self.frames.items():
            for c in ("residual", "mask"):
                if c not in f.columns:
                    raise PhevcalError(f"residual frame of test '{tid}' lacks column '{c}'", channel=c)
        if not self.fit_tests:
            self.fit_tests = list(self.frames)

    @property
    def effect_key(self) -> str:
        return TARGETS[self.target]["effect_key"]

    @property
    def unit(self) -> str:
        return TARGETS[self.target]["unit"]

    def filt(self, x: np.ndarray) -> np.ndarray:
        """What the residual is made of, applied to a basis (or a model heat flow): the centred
        smoothing, then the sensor's lag (:func:`sensor_lag`). Columns of a 2-D array are separate."""
        return sensor_lag(smooth(x, self.smooth_w), self.sensor_tau_s, self.dt_s)

    def masked(self, tid: str) -> np.ndarray:
        f = self.frames[tid]
        return (f["mask"].to_numpy(dtype=float) > 0) & np.isfinite(f["residual"].to_numpy(dtype=float))


def acf(x: np.ndarray, lags: int) -> np.ndarray:
    x = np.asarray(x, dtype=float) - np.mean(x)
    d = float(x @ x)
    if d <= 0 or len(x) < 3:
        return np.zeros(lags + 1)
    return np.array([1.0] + [float(x[:-k] @ x[k:]) / d for k in range(1, lags + 1)])


def lag1_autocorr(parts: list[np.ndarray]) -> float:
    """Pooled lag-1 autocorrelation of residual pieces (one per test)."""
    num = den = 0.0
    for p in parts:
        p = np.asarray(p, dtype=float)
        if len(p) < 3:
            continue
        q = p - p.mean()
        num += float(q[:-1] @ q[1:])
        den += float(q @ q)
    return num / den if den > 0 else 0.0


def structure(td: TargetData, drivers: dict | None = None) -> dict:
    """Bias, variance, autocorrelation and structured share of the residual on the fit tests."""
    parts = [td.frames[t]["residual"].to_numpy(dtype=float)[td.masked(t)] for t in td.fit_tests]
    r = np.concatenate(parts) if parts else np.zeros(0)
    if r.size == 0:
        return {"target": td.target, "unit": td.unit, "n_rows": 0}
    a = np.mean([acf(p, min(60, len(p) - 1)) for p in parts if len(p) > 61], axis=0) if any(
        len(p) > 61 for p in parts) else acf(r, 1)
    below = np.where(a < np.exp(-1))[0]
    out = {
        "target": td.target, "unit": td.unit, "n_rows": int(r.size), "n_tests": len(td.fit_tests),
        "bias": float(r.mean()), "variance": float(r.var()), "rms": float(np.sqrt(np.mean(r ** 2))),
        "autocorr_lag1": float(a[1]) if len(a) > 1 else 0.0,
        "corr_time_s": float(below[0] * td.dt_s) if below.size else float((len(a) - 1) * td.dt_s),
    }
    if drivers is not None:
        out["structured_share"] = drivers.get("structured_share")
        out["noise_share"] = None if drivers.get("structured_share") is None else 1.0 - drivers["structured_share"]
        out["driving_signals"] = drivers.get("ranking", [])
    return out


def error_metrics(measured: np.ndarray, predicted: np.ndarray) -> dict:
    """MAE, MSE and MRE (Σ|e| / Σ|measured|) of the finite rows."""
    m = np.asarray(measured, dtype=float)
    p = np.asarray(predicted, dtype=float)
    ok = np.isfinite(m) & np.isfinite(p)
    e = p[ok] - m[ok]
    if e.size == 0:
        return {"mae": float("nan"), "mse": float("nan"), "mre": float("nan"), "n": 0}
    den = float(np.sum(np.abs(m[ok])))
    return {"mae": float(np.mean(np.abs(e))), "mse": float(np.mean(e ** 2)),
            "mre": float(np.sum(np.abs(e)) / den) if den > 0 else float("nan"), "n": int(e.size)}



def smooth(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving average over ``w`` steps (odd), edges padded with the end values."""
    x = np.asarray(x, dtype=float)
    if w <= 1 or len(x) < w:
        return x.copy() if x.ndim else x
    pad = w // 2
    if x.ndim == 1:
        xp = np.r_[np.full(pad, x[0]), x, np.full(pad, x[-1])]
        return np.convolve(xp, np.ones(w) / w, "valid")
    return np.column_stack([smooth(x[:, j], w) for j in range(x.shape[1])])


def sensor_lag(x: np.ndarray, tau_s: float, dt_s: float = 1.0) -> np.ndarray:
    """A series (1-D, or columns of a 2-D array) through a first-order sensor from a zero state:
    ``y_k = y_{k-1} + a (x_k - y_{k-1})``, ``a = 1 - exp(-dt/tau)``, ``y_{-1} = 0``.

    Why zero: with the plant's sensor (``phevcal.physics.thermal.sensor_step``) reading the coolant
    from the test's start, the sensed temperature's rate ``C (S_k - S_{k-1}) / dt`` is exactly this
    lag of the heat flow ``C (T_k - T_{k-1}) / dt``; so a heat-flow term seen in the sensed rate is
    its basis through this lag. ``tau_s <= 0``: ``x`` unchanged.
    """
    from phevcal.physics.thermal import sensor_lag_series
    return sensor_lag_series(x, tau_s, dt_s, from_zero=True)
