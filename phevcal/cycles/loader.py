"""Loader for built-in and user drive cycles (see ``phevcal.cycles``)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

DATA_DIR = Path(__file__).resolve().parent / "data"

# name -> (file, description). "ftp75" is composed from UDDS in code.
BUILTIN_CYCLES: dict[str, tuple[str | None, str]] = {
    "nedc": ("nedc.csv", "NEDC (ECE-15 x4 + EUDC)"),
    "wltc": ("wltc_class3b.csv", "WLTC class 3b"),
    "udds": ("udds.csv", "UDDS (FTP-72)"),
    "hwfet": ("hwfet.csv", "HWFET (US highway)"),
    "us06": ("us06.csv", "US06 (aggressive supplemental FTP)"),
    "ftp75": (None, "FTP-75 = UDDS + 600 s soak + first 505 s of UDDS"),
}
ALIASES = {"wltc3b": "wltc", "wltc_class3b": "wltc", "wltc_3b": "wltc", "ftp72": "udds", "ftp": "ftp75",
           "ftp-75": "ftp75", "hwy": "hwfet"}

FTP75_SOAK_S = 600
FTP75_HOT_PHASE_S = 505
MAX_SPEED_MPS = 80.0  # 288 km/h: anything above is a unit mistake, not a drive cycle


@dataclass(frozen=True)
class Cycle:
    """A speed trace. ``time_s`` strictly increasing from 0, ``speed_mps`` >= 0, same length."""

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    source: str = ""
    description: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def distance_km(self) -> float:
        """Trapezoidal integral of speed over time (km)."""
        return float(np.trapezoid(self.speed_mps, self.time_s) / 1000.0)

    @property
    def n_samples(self) -> int:
        return int(self.time_s.size)

    @property
    def max_speed_mps(self) -> float:
        return float(self.speed_mps.max())

    @property
    def mean_speed_mps(self) -> float:
        return self.distance_km * 1000.0 / self.duration_s if self.duration_s > 0 else 0.0

    def accel_mps2(self) -> np.ndarray:
        """Acceleration by central differences (forward/backward at the ends)."""
        if self.time_s.size < 2:
            return np.zeros_like(self.speed_mps)
        return np.gradient(self.speed_mps, self.time_s)

    def resample(self, dt_s: float) -> "Cycle":
        """Linear interpolation onto a uniform grid 0, dt, 2dt, ... <= duration."""
        if not (dt_s > 0 and np.isfinite(dt_s)):
            raise PhevcalError(f"resample step must be > 0, got {dt_s}", channel="dt_s",
                               fix="pass a positive step in seconds, e.g. 0.1 or 1.0")
        t0 = self.time_s[0]
        n = int(np.floor(self.duration_s / dt_s + 1e-9)) + 1
        t = t0 + np.arange(n) * dt_s
        v = np.interp(t, self.time_s, self.speed_mps)
        return Cycle(self.name, t - t0, v, self.source, self.description, dict(self.meta, dt_s=dt_s))

    def summary(self) -> dict:
        return {"name": self.name, "description": self.description, "samples": self.n_samples,
                "duration_s": self.duration_s, "distance_km": round(self.distance_km, 3),
                "max_speed_kmh": round(self.max_speed_mps * 3.6, 1),
                "mean_speed_kmh": round(self.mean_speed_mps * 3.6, 1), "source": self.source}


def list_cycles() -> list[str]:
    """Names of the built-in cycles."""
    return list(BUILTIN_CYCLES)


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise PhevcalError(f"cannot read cycle file ({e.strerror})", file=path,
                           fix="pass an existing CSV with columns time_s,speed_mps") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise PhevcalError("cycle file is empty", file=path, fix="write a header time_s,speed_mps and rows")
    header = [c.strip() for c in rows[0]]
    speed_col = _speed_column(header, path)
    it, iv = header.index("time_s"), header.index(speed_col)
    t = np.empty(len(rows) - 1)
    v = np.empty(len(rows) - 1)
    for k, r in enumerate(rows[1:]):
        for arr, idx, col in ((t, it, "time_s"), (v, iv, speed_col)):
            try:
                arr[k] = float(r[idx])
            except (IndexError, ValueError):
                raise PhevcalError(f"value {r[idx] if idx < len(r) else '<missing>'!r} is not a number",
                                   file=path, channel=col, rows=f"row {k + 2}",
                                   fix="every row needs numeric time_s and speed_mps") from None
    return t, v, speed_col


# A cycle file's speed column: a cycle's own name, else a dyno log's canonical channel
# (docs/CHANNELS.md), so that a measured log (or an ingested dataset's test file) is a speed trace.
SPEED_COLUMNS = ("speed_mps", "veh_speed_mps")
PARQUET_SUFFIXES = (".parquet", ".pq")
LOG_SPEED_NOISE_MPS = 0.1   # standstill noise of a dyno roller-speed channel (synth: sd 0.005 m/s)


def _speed_column(header: list[str], path: Path) -> str:
    if "time_s" not in header:
        raise PhevcalError(f"missing column 'time_s' (found {header[:12]})", file=path, channel="time_s",
                           fix="a cycle file has the columns time_s,speed_mps (or a log's veh_speed_mps), "
                               "speed in m/s")
    for col in SPEED_COLUMNS:
        if col in header:
            return col
    raise PhevcalError(f"missing column 'speed_mps' (found {header[:12]})", file=path, channel="speed_mps",
                       fix="a cycle file has the columns time_s,speed_mps (or a log's veh_speed_mps), "
                           "speed in m/s")


def _read_parquet(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    import pyarrow.parquet as pq
    try:
        schema = pq.read_schema(path)
    except Exception as e:  # noqa: BLE001 -- pyarrow raises several types for a non-Parquet file
        raise PhevcalError(f"cannot read the cycle file as Parquet ({type(e).__name__}: {e})", file=path,
                           fix="pass a Parquet log with time_s and veh_speed_mps, or a CSV time_s,speed_mps") from None
    col = _speed_column(list(schema.names), path)
    tab = pq.read_table(path, columns=["time_s", col])
    t = tab.column("time_s").to_numpy(zero_copy_only=False).astype(float)
    v = tab.column(col).to_numpy(zero_copy_only=False).astype(float)
    return t, v, col


def _read_trace(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    if path.suffix.lower() in PARQUET_SUFFIXES:
        return _read_parquet(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise PhevcalError(f"cannot read cycle file ({e.strerror})", file=path,
                           fix="pass an existing CSV with columns time_s,speed_mps") from None
    if head == b"PAR1":
        return _read_parquet(path)
    try:
        return _read_csv(path)
    except UnicodeDecodeError:
        raise PhevcalError("the cycle file is neither text (CSV) nor Parquet", file=path,
                           fix="pass a CSV time_s,speed_mps or a Parquet log with time_s,veh_speed_mps "
                               "(an MDF4 log: ingest it first and pass the dataset's test .parquet)") from None


def validate_trace(t: np.ndarray, v: np.ndarray, *, file=None) -> None:
    """Raise PhevcalError for a trace no stage could drive."""
    if t.size < 2:
        raise PhevcalError(f"a cycle needs at least 2 samples, got {t.size}", file=file,
                           fix="add rows time_s,speed_mps")
    for arr, col in ((t, "time_s"), (v, "speed_mps")):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise PhevcalError(f"{bad.size} NaN/inf values", file=file, channel=col,
                               rows=_rows(bad), fix="fill or remove those rows")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise PhevcalError("time is not strictly increasing", file=file, channel="time_s",
                           rows=_rows(bad + 1), fix="sort the rows by time and remove duplicates")
    bad = np.flatnonzero(v < 0)
    if bad.size:
        raise PhevcalError(f"negative speed (min {v.min():.3f} m/s)", file=file, channel="speed_mps",
                           rows=_rows(bad), fix="speeds are >= 0 in m/s")
    bad = np.flatnonzero(v > MAX_SPEED_MPS)
    if bad.size:
        raise PhevcalError(f"speed above {MAX_SPEED_MPS} m/s (max {v.max():.1f})", file=file,
                           channel="speed_mps", rows=_rows(bad),
                           fix="speed_mps is in m/s: divide km/h by 3.6")


def _rows(idx: np.ndarray) -> str:
    # data row k is file line k+2 (header on line 1)
    lines = idx + 2
    if lines.size == 1:
        return f"row {lines[0]}"
    return f"rows {lines[0]}-{lines[-1]} ({lines.size} rows)"


def load_cycle(name_or_path: str | Path) -> Cycle:
    """A built-in cycle by name (case-insensitive, see :func:`list_cycles`) or a CSV file path."""
    key = str(name_or_path).strip().lower()
    key = ALIASES.get(key, key)
    if key in BUILTIN_CYCLES:
        if key == "ftp75":
            u = load_cycle("udds")
            n_hot = FTP75_HOT_PHASE_S + 1  # samples 0..505 s
            t_soak = np.arange(1, FTP75_SOAK_S + 1) + u.time_s[-1]
            t_hot = u.time_s[1:n_hot] + t_soak[-1]
            t = np.concatenate([u.time_s, t_soak, t_hot])
            v = np.concatenate([u.speed_mps, np.zeros(FTP75_SOAK_S), u.speed_mps[1:n_hot]])
            return Cycle("ftp75", t, v, "built from udds.csv", BUILTIN_CYCLES["ftp75"][1],
                         {"soak_start_s": float(u.time_s[-1]), "soak_end_s": float(t_soak[-1])})
        fname, desc = BUILTIN_CYCLES[key]
        path = DATA_DIR / fname
        t, v, _ = _read_csv(path)
        validate_trace(t, v, file=path)
        return Cycle(key, t, v, f"phevcal/cycles/data/{fname}", desc)
    path = Path(name_or_path)
    if not path.exists():
        raise PhevcalError(f"unknown cycle '{name_or_path}' (not a built-in name and no such file)",
                           file=None, fix=f"use one of {list_cycles()}, a CSV path with time_s,speed_mps or a Parquet log")
    if path.is_dir():
        raise PhevcalError("the cycle path is a directory", file=path,
                           fix="pass one file: a CSV time_s,speed_mps or a Parquet log (e.g. one test of a dataset)")
    t, v, col = _read_trace(path)
    meta = {"speed_channel": col}
    if col == "veh_speed_mps":
        # a measured log: the roller-speed sensor's noise dips just below zero at standstill; those
        # samples (within LOG_SPEED_NOISE_MPS) are read as 0 and counted, anything more negative is an error
        noise = (v < 0) & (v >= -LOG_SPEED_NOISE_MPS)
        meta["negative_speed_samples_set_to_zero"] = int(noise.sum())
        v = np.where(noise, 0.0, v)
    validate_trace(t, v, file=path)
    return Cycle(path.stem, t - t[0] if t[0] != 0 else t, v, str(path),
                 "user cycle" if col == "speed_mps" else "speed trace of a measured log", meta)
