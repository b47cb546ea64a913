"""Readers: one source file -> a :class:`RawLog` (source channel names, float arrays, units).

Formats (chosen by extension, or ``fmt=``):

- ``d3``: Argonne D3 text export, comma separated, header ``Name[unit],Name[unit],...`` (``.txt``)
- ``csv``: a CSV with a header row; units optional as ``name[unit]`` or ``name (unit)`` suffixes
- ``parquet``: a Parquet file; units optional in each field's metadata (key ``unit``)
- ``mdf``: MDF4 / MF4 (also MDF3 ``.mdf/.dat``) through asammdf; channels recorded at
  different rates are brought onto one time base, the timestamps of the fastest channel group,
  by linear interpolation (the method is recorded in ``RawLog.notes``)

Every problem with the file itself (empty, truncated, binary, non-numeric values, unreadable)
raises :class:`PhevcalError` naming the file and, where it can, the row and channel.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

FORMATS = ("d3", "csv", "parquet", "mdf")
_EXT = {".txt": "d3", ".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".mf4": "mdf", ".mdf": "mdf",
        ".mf3": "mdf", ".dat": "mdf"}
_BRACKET = re.compile(r"^\s*(.*?)\s*\[([^\[\]]*)\]\s*$")
_PAREN = re.compile(r"^\s*(.*?)\s*\(([^()]*)\)\s*$")
# Names a source may give its time channel, when no mapping says which one it is.
TIME_NAMES = ("time_s", "time", "t", "times", "timestamp", "zeit")


@dataclass
class RawLog:
    """One source file, read: ``columns[name]`` float64 arrays of equal length, ``units[name]``
    the unit the source states (None if it states none), ``time`` the source name of the
    time channel (None if not known yet)."""

    path: Path
    fmt: str
    columns: dict[str, np.ndarray]
    units: dict[str, str | None]
    time: str | None = None
    notes: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)  # file-level metadata (Parquet schema keys, MDF header comment)

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


def detect_format(path: Path, fmt: str | None = None) -> str:
    if fmt:
        f = fmt.lower()
        f = {"mf4": "mdf", "mdf4": "mdf", "txt": "d3", "pq": "parquet"}.get(f, f)
        if f not in FORMATS:
            raise PhevcalError(f"unknown format '{fmt}'", file=path, fix=f"use --format one of {list(FORMATS)}")
        return f
    f = _EXT.get(path.suffix.lower())
    if f is None:
        raise PhevcalError(f"cannot tell the format from the extension '{path.suffix}'", file=path,
                           fix=f"rename it or pass --format one of {list(FORMATS)}")
    return f


def read_log(path, fmt: str | None = None) -> RawLog:
    path = Path(path)
    if not path.is_file():
        raise PhevcalError("no such file", file=path, fix="check the path")
    if path.stat().st_size == 0:
        raise PhevcalError("the file is empty", file=path, fix="re-export the log from the test cell")
    f = detect_format(path, fmt)
    return {"d3": _read_text, "csv": _read_text, "parquet": _read_parquet, "mdf": _read_mdf}[f](path, f)


# ---------------------------------------------------------------------------- text (D3, CSV)
def split_unit(header: str) -> tuple[str, str | None]:
    """``'Dyno_Spd[mph]'`` -> ``('Dyno_Spd', 'mph')``; ``'speed (km/h)'`` -> ``('speed', 'km/h')``."""
    m = _BRACKET.match(header) or _PAREN.match(header)
    if m and m.group(1):
        return m.group(1), m.group(2).strip()
    return header.strip(), None


def _check_text(path: Path) -> str:
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if b"\x00" in head:
        raise PhevcalError("binary content in a text log (NUL bytes)", file=path,
                           fix="this is not a CSV/D3 text export; pass the right file or --format")
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        if e.start < len(head) - 4:  # not just a multi-byte char cut at the 64 KiB boundary
            try:
                text = head.decode("latin-1")
                if sum(ch.isprintable() or ch in "\r\n\t" for ch in text) < 0.95 * len(text):
                    raise ValueError
            except ValueError:
                raise PhevcalError(f"not text: undecodable bytes at offset {e.start}", file=path,
                                   fix="this is not a CSV/D3 text export; pass the right file or --format") from None
        else:
            text = head[:e.start].decode("utf-8")
    first = text.splitlines()[0] if text.splitlines() else ""
    if not first.strip():
        raise PhevcalError("no header row (first line is empty)", file=path,
                           fix="the first line must name the channels, e.g. Time[s],Dyno_Spd[mph]")
    if "," not in first and ";" not in first and "\t" not in first:
        raise PhevcalError("header row has a single column; expected comma-separated channel names",
                           file=path, fix="export as comma-separated text with a header row")
    return first


def _not_number(x: str) -> bool:
    try:
        float(x)
        return False
    except ValueError:
        return x.strip().lower() not in ("", "nan", "na", "null")


def _locate_bad_row(path: Path, delim: str, ncols: int) -> str | None:
    """Row (1-based data row) of the first line whose field count differs from the header's."""
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        rd = csv.reader(fh, delimiter=delim)
        next(rd, None)
        for i, row in enumerate(rd, start=1):
            if row and len(row) != ncols:
                return f"data row {i} (line {i + 1}) has {len(row)} fields, header has {ncols}"
    return None


def _read_text(path: Path, fmt: str) -> RawLog:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    first = _check_text(path)
    delim = max([",", ";", "\t"], key=first.count)
    headers = next(csv.reader(io.StringIO(first.lstrip("\ufeff")), delimiter=delim))
    names, units = [], {}
    for h in headers:
        n, u = split_unit(h)
        if not n:
            raise PhevcalError("empty channel name in the header", file=path,
                               fix="name every column in the first line")
        if n in units:
            raise PhevcalError("channel named twice in the header", file=path, channel=n,
                               fix="rename one of the columns or drop it")
        names.append(n)
        units[n] = u
    skip = 1
    if fmt == "csv":
        # a second header row of units ("s,km/h,rpm"), as many dyno PCs write it
        with open(path, encoding="utf-8", errors="replace") as fh:
            fh.readline()
            second = next(csv.reader([fh.readline()], delimiter=delim), [])
        if len(second) == len(names) and all(_not_number(x) for x in second) and any(x.strip() for x in second):
            for n, u in zip(names, second):
                u = u.strip().strip("[]()")
                if units[n] is None and u:
                    units[n] = u
            skip = 2
    if fmt == "d3":
        missing = [n for n in names if units[n] is None]
        if missing:
            raise PhevcalError(f"D3 header without a [unit] for {missing[:5]}", file=path,
                               fix="D3 exports name every channel Name[unit]; pass --format csv and a --mapping otherwise")
    try:
        tbl = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(skip_rows=skip, column_names=names, block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter=delim),
            convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names},
                                                 strings_can_be_null=True,
                                                 null_values=["", "NaN", "nan", "NA", "null", "-nan"]))
    except pa.ArrowInvalid as e:
        msg = str(e).splitlines()[0]
        where = _locate_bad_row(path, delim, len(names)) if "columns" in msg else None
        if where:
            raise PhevcalError(f"malformed or truncated: {where}", file=path,
                               fix="re-export the log; a truncated last line means the copy was cut short") from None
        m = re.search(r"column #?(\d+)", msg) or re.search(r"In CSV column #(\d+)", msg)
        ch = names[int(m.group(1))] if m and int(m.group(1)) < len(names) else None
        raise PhevcalError(f"cannot read as numbers: {msg[:200]}", file=path, channel=ch,
                           fix="every value must be a number (or empty/NaN for missing)") from None
    if tbl.num_rows == 0:
        raise PhevcalError("header only, no data rows", file=path, fix="re-export the log with its data")
    cols = {n: _to_np(tbl.column(n)) for n in names}
    return RawLog(path, fmt, cols, units, time=_guess_time(names))


def _to_np(col) -> np.ndarray:
    """A pyarrow (chunked) numeric array as float64 numpy, nulls as NaN (no pandas round trip)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    chunks = [pc.fill_null(c.cast(pa.float64()), np.nan) if c.null_count else c.cast(pa.float64())
              for c in getattr(col, "chunks", [col])]
    if not chunks:
        return np.empty(0)
    arrs = [c.to_numpy(zero_copy_only=False) for c in chunks]
    return arrs[0] if len(arrs) == 1 else np.concatenate(arrs)


def _guess_time(names) -> str | None:
    low = {n.lower(): n for n in names}
    for t in TIME_NAMES:
        if t in low:
            return low[t]
    return None


# ---------------------------------------------------------------------------- Parquet
def _read_parquet(path: Path, fmt: str) -> RawLog:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        tbl = pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise PhevcalError(f"not a readable Parquet file ({str(e).splitlines()[0][:160]})", file=path,
                           fix="the file may be truncated: copy it again from the source") from None
    if tbl.num_rows == 0:
        raise PhevcalError("no rows", file=path, fix="write the log with its data")
    cols, units = {}, {}
    for fld in tbl.schema:
        col = tbl.column(fld.name)
        t = fld.type
        if pa.types.is_timestamp(t) or pa.types.is_duration(t):
            arr = _to_np(col.cast(pa.int64()))
            unit_scale = {"s": 1, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}[t.unit]
            cols[fld.name] = (arr - (arr[0] if pa.types.is_timestamp(t) else 0)) * unit_scale
            units[fld.name] = "s"
            continue
        if not (pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)):
            raise PhevcalError(f"column of type {t}, not numeric", file=path, channel=fld.name,
                               fix="store channels as numbers; map or drop text columns before ingest")
        cols[fld.name] = _to_np(col)
        meta = fld.metadata or {}
        u = meta.get(b"unit") or meta.get(b"units")
        units[fld.name] = u.decode() if u is not None else None
    meta = {}
    for k, v in (tbl.schema.metadata or {}).items():
        key = k.decode(errors="replace")
        if key in ("pandas", "ARROW:schema"):
            continue
        try:
            meta[key] = json.loads(v)
        except (ValueError, UnicodeDecodeError):
            meta[key] = v.decode(errors="replace")[:2000]
    return RawLog(path, fmt, cols, units, time=_guess_time(list(cols)), meta=meta)


# ---------------------------------------------------------------------------- MDF4
def _read_mdf(path: Path, fmt: str) -> RawLog:
    import logging

    logging.getLogger("asammdf").setLevel(logging.CRITICAL)
    from asammdf import MDF

    failure = None
    try:
        mdf = MDF(str(path))
    except Exception as e:  # asammdf raises many types for a damaged file
        failure = f"{type(e).__name__}: {str(e)[:160]}"
    if failure is not None:
        # the half-built MDF object complains from its __del__ when collected; collect it here, quietly
        import gc
        import sys

        hook = sys.unraisablehook
        sys.unraisablehook = lambda *_: None
        try:
            gc.collect()
        finally:
            sys.unraisablehook = hook
        raise PhevcalError(f"not a readable MDF file ({failure})", file=path,
                           fix="the file may be truncated: copy it again from the test cell")
    meta = {}
    with contextlib.suppress(Exception):
        txt = getattr(mdf.header, "description", None) or mdf.header.comment
        if txt:
            try:
                meta["header_comment"] = json.loads(txt)
            except ValueError:
                meta["header_comment"] = str(txt)[:2000]
    dupes: set[str] = set()
    try:
        signals = {}
        for gi, grp in enumerate(mdf.groups):
            master = mdf.masters_db.get(gi)
            for ci, ch in enumerate(grp.channels):
                if ci == master:
                    continue
                name = ch.name
                if name in signals:
                    dupes.add(name)
                    continue  # the same label in two groups: the first one is used (noted below)
                try:
                    sig = mdf.get(group=gi, index=ci, raw=False)
                except Exception as e:
                    raise PhevcalError(f"cannot read the channel ({type(e).__name__}: {str(e)[:120]})",
                                       file=path, channel=name,
                                       fix="the file may be truncated: copy it again from the test cell") from None
                samples = np.asarray(sig.samples)
                if samples.ndim != 1 or samples.dtype.kind not in "biuf":
                    continue  # arrays / text / byte channels are not log signals
                signals[name] = (np.asarray(sig.timestamps, dtype=np.float64), samples.astype(np.float64),
                                 (sig.unit or None))
    finally:
        mdf.close()
    if not signals:
        raise PhevcalError("no numeric channels", file=path, fix="record at least time and vehicle speed")
    # each channel's own time base must be strictly increasing before anything is interpolated
    for name, (ts, _, _) in signals.items():
        d = np.diff(ts)
        bad = np.flatnonzero(~(d > 0))
        if bad.size:
            i = int(bad[0])
            what = "duplicated" if d[i] == 0 else ("goes backwards" if d[i] < 0 else "is NaN")
            raise PhevcalError(f"time stamps of this channel's group: time {what} at sample {i + 1} "
                               f"({bad.size} such steps)", file=path, channel=name, rows=f"rows {i}-{i + 1}",
                               fix="re-export the recording; the logger clock must be monotonic")
    # the time base: the fastest-sampled channel group, over its own span
    rates = {n: (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else 0.0
             for n, (ts, _, _) in signals.items()}
    base_name = max(rates, key=lambda n: (rates[n], len(signals[n][0])))
    tb = signals[base_name][0]
    cols, units, notes = {"time": tb.copy()}, {"time": "s"}, []
    distinct = sorted({round(r, 6) for r in rates.values()})
    for name, (ts, vals, unit) in signals.items():
        if ts is tb or (len(ts) == len(tb) and np.array_equal(ts, tb)):
            cols[name] = vals
        else:
            cols[name] = np.interp(tb, ts, vals, left=np.nan, right=np.nan) if len(ts) > 1 else np.full(len(tb), np.nan)
        units[name] = unit
    if dupes:
        notes.append(f"{len(dupes)} channel name(s) recorded in several groups, the first group's used: "
                     f"{sorted(dupes)[:10]}")
    if len(distinct) > 1:
        notes.append(f"channels recorded at {len(distinct)} rates ({distinct[0]:g}..{distinct[-1]:g} Hz) were "
                     f"interpolated linearly onto the time base of '{base_name}' ({rates[base_name]:g} Hz)")
    return RawLog(path, fmt, cols, units, time="time", notes=notes, meta=meta)
