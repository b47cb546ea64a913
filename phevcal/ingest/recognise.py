"""Recognise which standard drive cycle a log drove, and how many times back to back.

The log's speed (1 Hz) is compared with each built-in cycle (``phevcal.cycles``) at every time
offset: the root-mean-square speed difference over the cycle's length, computed for all offsets
at once by FFT correlation. Offsets where it is below ``RMSE_THRESHOLD_MPS`` are matches; the
best non-overlapping matches are counted as repetitions. The cycle whose matches cover the
largest part of the log (at least ``MIN_COVERAGE``) is reported.
"""

from __future__ import annotations

import numpy as np

from phevcal.cycles import load_cycle

CANDIDATES = ("udds", "hwfet", "us06", "nedc", "wltc", "ftp75")
RMSE_THRESHOLD_MPS = 1.5  # a driven trace follows the schedule within the regulation's tolerance band
MIN_COVERAGE = 0.6
_CACHE: dict[str, np.ndarray] = {}


def _cycle_speed(name: str) -> np.ndarray:
    if name not in _CACHE:
        c = load_cycle(name).resample(1.0)
        _CACHE[name] = np.asarray(c.speed_mps, dtype=float)
    return _CACHE[name]


def _sliding_rmse(s: np.ndarray, c: np.ndarray) -> np.ndarray:
    """RMSE between c and every window s[L:L+M] (L = 0..N-M)."""
    n, m = len(s), len(c)
    size = 1 << int(np.ceil(np.log2(n + m)))
    corr = np.fft.irfft(np.fft.rfft(s, size) * np.conj(np.fft.rfft(c, size)), size)[: n - m + 1]
    cs = np.concatenate(([0.0], np.cumsum(s * s)))
    ss = cs[m:] - cs[: n - m + 1]
    mse = (ss - 2 * corr + float(c @ c)) / m
    return np.sqrt(np.clip(mse, 0, None))


def recognise(time_s: np.ndarray, speed_mps: np.ndarray) -> dict:
    t1 = np.arange(0.0, float(time_s[-1] - time_s[0]) + 1e-9, 1.0)
    s = np.interp(t1 + time_s[0], time_s, speed_mps)
    best = None
    for name in CANDIDATES:
        c = _cycle_speed(name)
        m = len(c)
        pad = m // 20  # a log cut a few seconds short of the schedule still matches
        sp = np.concatenate((np.zeros(pad), s, np.zeros(pad)))
        if len(sp) < m:
            continue
        rmse = _sliding_rmse(sp, c)
        order = np.argsort(rmse)
        taken: list[int] = []
        for lag in order:
            if rmse[lag] > RMSE_THRESHOLD_MPS:
                break
            if all(abs(int(lag) - t) >= int(0.95 * m) for t in taken):
                taken.append(int(lag))
        if not taken:
            continue
        taken.sort()
        coverage = min(1.0, len(taken) * m / max(len(s), 1))
        cand = {"cycle": name, "repetitions": len(taken), "coverage_frac": round(coverage, 4),
                "start_s": [float(lag - pad) for lag in taken],
                "rmse_mps": [round(float(rmse[lag]), 4) for lag in taken]}
        key = (coverage, -float(np.mean(cand["rmse_mps"])))
        if coverage >= MIN_COVERAGE and (best is None or key > best[0]):
            best = (key, cand)
    if best is None:
        return {"cycle": None, "repetitions": 0, "method": _method()}
    return dict(best[1], method=_method())


def _method() -> str:
    return (f"sliding speed RMSE against built-in cycles {list(CANDIDATES)}; match <= {RMSE_THRESHOLD_MPS} m/s, "
            f"coverage >= {MIN_COVERAGE}")
