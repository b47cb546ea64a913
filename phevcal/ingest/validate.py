"""Validation of one mapped log, reported with channel and row ranges.

Checks (errors fail the file; warnings are repaired and recorded in the manifest):

| check | error when | warning (repaired) when |
|---|---|---|
| time | NaN, duplicated or decreasing time stamps | - |
| gap | a time step longer than ``max_gap_s`` | a step > 1.5x the median step (interpolated) |
| nan | a channel is all NaN; a NaN run longer than ``max_gap_s`` | a shorter NaN run (interpolated) |
| range | > ``spike_max_samples`` consecutive values outside the channel's physical range | a shorter run (clipped to the range) |
| dead | a required channel is constant over the whole log | another channel is constant |
| required | a channel needed by a stage named with ``--for`` is missing | - |

Rows are 0-based data rows of the source file (after its header), with the time span.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.schema import CHANNELS, REQUIRED_ALWAYS, REQUIRED_FOR

DEFAULT_MAX_GAP_S = 5.0
DEFAULT_SPIKE_MAX_SAMPLES = 3


@dataclass
class Issue:
    severity: str  # "error" | "warning"
    check: str
    message: str
    channel: str | None = None
    rows: str | None = None
    fix: str | None = None

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}

    def line(self, file=None) -> str:
        return str(PhevcalError(self.message, file=file, channel=self.channel, rows=self.rows, fix=self.fix))


def required_channels(stages) -> list[str]:
    req = list(REQUIRED_ALWAYS)
    for s in stages or ():
        if s not in REQUIRED_FOR:
            raise PhevcalError(f"unknown stage '{s}' for --for", channel="--for",
                               fix=f"use one of {sorted(REQUIRED_FOR)}")
        req += [c for c in REQUIRED_FOR[s] if c not in req]
    return req


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) index pairs of the True runs of ``mask``."""
    if not mask.any():
        return []
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def _rows(t: np.ndarray, a: int, b: int, n_more: int = 0) -> str:
    s = f"rows {a}-{b}" if b != a else f"row {a}"
    if np.isfinite(t[a]) and np.isfinite(t[b]):
        s += f" (t={t[a]:g}-{t[b]:g} s)" if b != a else f" (t={t[a]:g} s)"
    if n_more:
        s += f" and {n_more} more range{'s' if n_more > 1 else ''}"
    return s


def validate(cols: dict[str, np.ndarray], required: list[str], *, max_gap_s: float = DEFAULT_MAX_GAP_S,
             spike_max_samples: int = DEFAULT_SPIKE_MAX_SAMPLES) -> tuple[dict[str, np.ndarray], list[Issue]]:
    """Check ``cols`` (canonical names and units); return repaired columns and the issues."""
    issues: list[Issue] = []
    missing = [c for c in required if c not in cols]
    if missing:
        issues.append(Issue("error", "required", f"required channels missing: {missing}",
                            channel=missing[0],
                            fix="map them in a --mapping file, or drop the stage from --for"))
    t = cols.get("time_s")
    if t is None:
        return cols, issues
    n = len(t)
    if n < 2:
        issues.append(Issue("error", "time", f"only {n} sample(s)", channel="time_s",
                            fix="a log needs at least two samples"))
        return cols, issues
    nan_t = np.isnan(t)
    if nan_t.any():
        r = runs(nan_t)
        issues.append(Issue("error", "time", "time stamps are NaN", channel="time_s",
                            rows=_rows(t, *r[0], len(r) - 1), fix="every row needs a time stamp"))
        return cols, issues
    dt = np.diff(t)
    back = dt < 0
    dup = dt == 0
    for mask, what in ((back, "time goes backwards"), (dup, "duplicated time stamps")):
        if mask.any():
            r = runs(mask)
            a, b = r[0]
            issues.append(Issue("error", "time", f"{what} ({int(mask.sum())} steps)", channel="time_s",
                                rows=_rows(t, a, b + 1, len(r) - 1),
                                fix="time must be strictly increasing: split concatenated tests into files, "
                                    "or drop the repeated rows"))
    if back.any() or dup.any():
        return cols, issues
    med = float(np.median(dt))
    big = dt > max(1.5 * med, 1e-12)
    if big.any():
        too_long = big & (dt > max_gap_s)  # a slow but regular logger is not a gap
        if too_long.any():
            r = runs(too_long)
            issues.append(Issue("error", "gap", f"time gap of {dt[too_long].max():g} s (> {max_gap_s:g} s)",
                                channel="time_s", rows=_rows(t, r[0][0], r[0][1] + 1, len(r) - 1),
                                fix="split the log at the gap, or raise --max-gap-s"))
        short = big & ~too_long
        if short.any():
            r = runs(short)
            issues.append(Issue("warning", "gap", f"{int(short.sum())} short time gaps (longest {dt[short].max():g} s, "
                                f"median step {med:g} s) were interpolated", channel="time_s",
                                rows=_rows(t, r[0][0], r[0][1] + 1, len(r) - 1)))
    out = dict(cols)
    max_nan_samples = max_gap_s / med if med > 0 else 0
    for name, v in cols.items():
        if name == "time_s":
            continue
        ch = CHANNELS[name]
        is_req = name in required
        nan = np.isnan(v)
        if nan.all():
            issues.append(Issue("error", "nan", "all values are NaN (dead channel)",
                                channel=name, rows=_rows(t, 0, n - 1),
                                fix="check the logger for this channel, or remove it from the file / mapping"))
            continue
        if nan.any():
            r = runs(nan)
            long_ = [(a, b) for a, b in r if (t[min(b + 1, n - 1)] - t[max(a - 1, 0)]) > max_gap_s
                     and (b - a + 1) > max_nan_samples]
            if long_:
                issues.append(Issue("error", "nan", f"{len(long_)} NaN run(s) longer than {max_gap_s:g} s",
                                    channel=name, rows=_rows(t, *long_[0], len(long_) - 1),
                                    fix="cut the log to the valid part, or raise --max-gap-s"))
                continue
            good = ~nan
            v = np.interp(t, t[good], v[good])
            issues.append(Issue("warning", "nan", f"{len(r)} short NaN run(s), {int(nan.sum())} samples, interpolated",
                                channel=name, rows=_rows(t, *r[0], len(r) - 1)))
        out_of = (v < ch.lo) | (v > ch.hi)
        if out_of.any():
            r = runs(out_of)
            long_ = [(a, b) for a, b in r if b - a + 1 > spike_max_samples]
            if long_:
                a, b = long_[0]
                issues.append(Issue("error", "range", f"values outside the physical range [{ch.lo:g}, {ch.hi:g}] "
                                    f"{ch.unit} (e.g. {v[a]:g}), {int(out_of.sum())} samples", channel=name,
                                    rows=_rows(t, a, b, len(long_) - 1),
                                    fix="check the unit of this channel in the --mapping file (mph vs km/h? K vs °C?)"))
                continue
            v = np.clip(v, ch.lo, ch.hi)
            issues.append(Issue("warning", "range", f"{len(r)} spike(s) of <= {spike_max_samples} samples outside "
                                f"[{ch.lo:g}, {ch.hi:g}] {ch.unit} clipped", channel=name,
                                rows=_rows(t, *r[0], len(r) - 1)))
        if n >= 10 and v.min() == v.max():
            if is_req:
                issues.append(Issue("error", "dead", f"constant at {v[0]:g} {ch.unit} over the whole log (dead channel)",
                                    channel=name, rows=_rows(t, 0, n - 1),
                                    fix="check the sensor/logger, or drop the stage that needs it from --for"))
                continue
            issues.append(Issue("warning", "dead", f"constant at {v[0]:g} {ch.unit} over the whole log", channel=name))
        out[name] = v
    return out, issues
