"""Log writers: CSV, Parquet, MDF4 (asammdf), always atomic (temp file, then rename).

The run's metadata (cycle, seed, start conditions, effects, truth deviations) travels with the
log: in Parquet as the schema key ``phevcal_synth`` (JSON), in MDF4 as the header comment
(JSON); CSV carries data only (canonical names and units, ``time_s`` first).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from phevcal.atomic import atomic_path
from phevcal.errors import PhevcalError
from phevcal.schema import CHANNELS

FORMATS = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".mf4": "mdf4", ".mdf": "mdf4"}
META_KEY = "phevcal_synth"


def format_for(path: str | Path, fmt: str | None = None) -> str:
    if fmt:
        f = fmt.lower()
        if f in ("mdf", "mf4"):
            f = "mdf4"
        if f not in ("csv", "parquet", "mdf4"):
            raise PhevcalError(f"unknown log format '{fmt}'", channel="--format", fix="use csv, parquet or mdf4")
        return f
    suf = Path(path).suffix.lower()
    if suf not in FORMATS:
        raise PhevcalError(f"cannot tell the log format from the suffix '{suf}'", file=path,
                           fix="name the output .csv, .parquet or .mf4, or pass --format")
    return FORMATS[suf]


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_log(frame: pd.DataFrame, path: str | Path, *, fmt: str | None = None, meta: dict | None = None,
              overwrite: bool = False, float32: bool = False) -> Path:
    """Write ``frame`` (canonical channels) to ``path`` atomically; returns the path."""
    path = Path(path)
    f = format_for(path, fmt)
    df = frame
    if float32:
        df = frame.copy()
        for c in df.columns:
            if c != "time_s" and df[c].dtype == np.float64:
                df[c] = df[c].astype(np.float32)
    meta_json = json.dumps(meta or {}, default=_json_default, sort_keys=True)
    with atomic_path(path, overwrite=overwrite) as tmp:
        if f == "csv":
            df.to_csv(tmp, index=False, float_format="%.6g")
        elif f == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq
            table = pa.Table.from_pandas(df, preserve_index=False)
            md = dict(table.schema.metadata or {})
            md[META_KEY.encode()] = meta_json.encode()
            table = table.replace_schema_metadata(md)
            pq.write_table(table, tmp, compression="zstd", compression_level=9)
        else:
            _write_mdf4(df, tmp, meta_json)
    return path


def _write_mdf4(df: pd.DataFrame, tmp: Path, meta_json: str) -> None:
    from asammdf import MDF, Signal

    t = df["time_s"].to_numpy(dtype=float)
    sigs = []
    for c in df.columns:
        if c == "time_s":
            continue
        unit = CHANNELS[c].unit if c in CHANNELS else ""
        sigs.append(Signal(samples=df[c].to_numpy(), timestamps=t, name=c, unit=unit))
    mdf = MDF(version="4.10")
    mdf.append(sigs, comment="phevcal synth")
    mdf.header.comment = meta_json
    # asammdf picks the container from the suffix: write to a .mf4 name, then move onto tmp.
    real = tmp.with_name(tmp.name + ".mf4")
    try:
        mdf.save(real, overwrite=True)
        real.replace(tmp)
    finally:
        mdf.close()
        if real.exists():
            real.unlink()


def read_meta(path: str | Path) -> dict:
    """Metadata a synth log carries (Parquet or MDF4); {} when none."""
    path = Path(path)
    f = format_for(path)
    if f == "parquet":
        import pyarrow.parquet as pq
        md = pq.read_schema(path).metadata or {}
        raw = md.get(META_KEY.encode())
        return json.loads(raw) if raw else {}
    if f == "mdf4":
        from asammdf import MDF
        with MDF(path) as m:
            txt = getattr(m.header, "description", None) or m.header.comment
            try:
                return json.loads(txt)
            except (TypeError, ValueError):
                return {}
    return {}
