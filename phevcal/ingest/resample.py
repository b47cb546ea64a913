"""Resampling to a uniform grid (``--rate-hz``, default 10 Hz).

Method (recorded in the manifest as ``METHOD``): the grid starts at the first time stamp and is
shifted so that ``time_s`` starts at 0; continuous channels are linearly interpolated
(``numpy.interp``); the on/off channels (``DISCRETE``) take the last sample at or before each
grid point (zero-order hold). When the source is sampled faster than the target, each
continuous channel is first averaged over a box one target step wide (anti-aliasing). A log
already on the target grid is passed through unchanged.
"""

from __future__ import annotations

import numpy as np

DISCRETE = ("clutch_s1", "clutch_s2")
METHOD = ("linear interpolation (numpy.interp) onto a uniform grid from t0, time_s shifted to start at 0; "
          "zero-order hold for clutch_s1, clutch_s2; box average one target step wide first when the "
          "source is faster than the target rate")


def resample(cols: dict[str, np.ndarray], rate_hz: float) -> tuple[dict[str, np.ndarray], dict]:
    t = cols["time_s"]
    dt = 1.0 / rate_hz
    t0 = float(t[0])
    span = float(t[-1] - t0)
    n = int(np.floor(span / dt + 1e-6)) + 1
    grid_rel = np.arange(n) * dt
    src_dt = float(np.median(np.diff(t)))
    info = {"rate_hz": rate_hz, "method": METHOD, "source_rate_hz": round(1.0 / src_dt, 6) if src_dt > 0 else None,
            "time_offset_s": t0}
    if len(t) == n and np.allclose(t - t0, grid_rel, rtol=0, atol=dt * 1e-6):
        info["passthrough"] = True
        out = dict(cols)
        out["time_s"] = grid_rel
        return out, info
    grid = grid_rel + t0
    out = {"time_s": grid_rel}
    box = src_dt < dt / 1.5
    if box:
        # cumulative trapezoid integral, then the mean over [g - dt/2, g + dt/2]
        lo = np.clip(grid - dt / 2, t[0], t[-1])
        hi = np.clip(grid + dt / 2, t[0], t[-1])
        width = hi - lo
    for name, v in cols.items():
        if name == "time_s":
            continue
        if name in DISCRETE:
            idx = np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1
            out[name] = v[np.clip(idx, 0, len(v) - 1)]
        elif box:
            c = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
            ci = np.interp(hi, t, c) - np.interp(lo, t, c)
            with np.errstate(invalid="ignore", divide="ignore"):
                m = np.where(width > 0, ci / np.where(width > 0, width, 1.0), np.interp(grid, t, v))
            out[name] = m
        else:
            out[name] = np.interp(grid, t, v)
    info["passthrough"] = False
    info["anti_alias_box"] = bool(box)
    return out, info
