"""The ingest stage: source files -> one validated, resampled, content-hashed dataset version.

``ingest(paths, name, ...)`` reads each file (streaming: one file in memory at a time), maps and
converts its channels, validates them, resamples, recognises the drive cycle, writes one zstd
Parquet per test into a temporary directory and, when every file passed (or ``skip_bad``),
renames it to ``artifacts/datasets/<name>/v<N>/``. The dataset hash covers the inputs (test id,
source sha256, format, mapping) and the parameters, so re-ingesting identical inputs finds the
existing version instead of writing a new one. A failure leaves the datasets directory as it was.

It returns an :class:`IngestResult`; it does not touch the tracking store (the CLI records runs).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal import refs
from phevcal import units as U
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_file, sha256_json
from phevcal.ingest import resample as RS
from phevcal.ingest.dataset import FORMAT, FORMAT_VERSION, MANIFEST, Dataset
from phevcal.ingest.mapping import Mapping, apply_mapping, layered, load_mapping
from phevcal.ingest.readers import detect_format, read_log
from phevcal.ingest.recognise import recognise
from phevcal.ingest.validate import (DEFAULT_MAX_GAP_S, DEFAULT_SPIKE_MAX_SAMPLES, Issue, required_channels,
                                     validate)
from phevcal.schema import CHANNELS

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
FUEL_DENSITY_SOURCE = "phevcal.units.GASOLINE_DENSITY_GPL (EN 228 typical gasoline)"


class IngestError(PhevcalError):
    """Validation failed; ``.report`` lists ``{file, problems: [issue dicts]}`` per rejected file."""

    def __init__(self, message, *, report, **kw):
        super().__init__(message, **kw)
        self.report = report


@dataclass
class IngestResult:
    manifest: dict
    path: Path
    reused: bool
    rejected: list[dict]
    sources: list[dict]  # {path, sha256, test_id}
    metrics: dict = field(default_factory=dict)


def test_id_for(path: Path) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", path.stem)


def _first(v):
    return None if v is None or len(v) == 0 else float(v[0])


def _summary(cols: dict[str, np.ndarray], density_gpl: float) -> dict:
    t = cols["time_s"]
    dist_km = float(np.trapezoid(cols["veh_speed_mps"], t) / 1000.0) if "veh_speed_mps" in cols else None
    fuel_g = float(np.trapezoid(cols["fuel_rate_gps"], t)) if "fuel_rate_gps" in cols else None
    fuel_l = None if fuel_g is None else fuel_g / density_gpl
    l100 = None
    if fuel_l is not None and dist_km is not None and dist_km > 0.01:
        l100 = fuel_l / dist_km * 100.0
    return {"duration_s": float(t[-1] - t[0]), "distance_km": dist_km, "fuel_g": fuel_g, "fuel_l": fuel_l,
            "fuel_l_per_100km": l100,
            "start": {"coolant_temp_c": _first(cols.get("coolant_temp_c")), "soc_frac": _first(cols.get("soc_frac")),
                      "ambient_temp_c": _first(cols.get("ambient_temp_c"))}}


# Source metadata a dataset keeps: only what describes the test, never the rest. A synth log's
# metadata also holds the virtual vehicle's truth (planted effects, deviations), which later
# stages (diagnose) must not see; it stays in the source file.
DECLARED_KEYS = ("cycle", "split")


def _declared(meta: dict) -> dict:
    out = {}
    for v in [meta] + [x for x in meta.values() if isinstance(x, dict)]:
        for k in DECLARED_KEYS:
            if k in v and isinstance(v[k], (str, int, float)) and k not in out:
                out[k] = v[k]
    return out


def _write_parquet(cols: dict[str, np.ndarray], path: Path, meta: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = ["time_s"] + [c for c in CHANNELS if c in cols and c != "time_s"]
    fields = [pa.field(n, pa.float64(), metadata={"unit": CHANNELS[n].unit}) for n in names]
    schema = pa.schema(fields, metadata={"phevcal": json.dumps(meta, sort_keys=True)})
    tbl = pa.Table.from_arrays([pa.array(np.ascontiguousarray(cols[n], dtype=np.float64)) for n in names],
                               schema=schema)
    pq.write_table(tbl, path, compression="zstd")


def _existing_with_hash(name: str, h: str) -> Path | None:
    for v in refs.versions("datasets", name):
        d = refs.kind_root("datasets") / name / f"v{v}"
        try:
            if json.loads((d / MANIFEST).read_text()).get("hash") == h:
                return d
        except (OSError, json.JSONDecodeError):
            continue
    return None


@contextlib.contextmanager
def _name_lock(name: str):
    """An exclusive lock on ``datasets/<name>/`` (fcntl.flock on a hidden ``.lock`` file)."""
    import fcntl

    lock = refs.kind_root("datasets") / name / ".lock"
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@contextlib.contextmanager
def _staging(name: str):
    """A temporary directory beside the dataset versions; removed with any parent it created,
    on failure, so the datasets directory is left exactly as it was."""
    root = refs.kind_root("datasets")
    created = [p for p in (root.parent, root, root / name) if not p.exists()]
    (root / name).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".ingest.", suffix=".tmp", dir=root / name))
    ok = False
    try:
        yield tmp
        ok = True
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if created and (not ok or not refs.versions("datasets", name)):
            if (root / name) in created:
                with contextlib.suppress(OSError):
                    (root / name / ".lock").unlink()
            for p in reversed(created):
                with contextlib.suppress(OSError):
                    p.rmdir()


def expand_inputs(paths) -> list[Path]:
    """Files as given; a directory stands for the log files directly in it (known extensions, sorted)."""
    from phevcal.ingest.readers import _EXT

    out = []
    for p in map(Path, paths):
        if p.is_dir():
            hits = sorted(x for x in p.iterdir() if x.is_file() and x.suffix.lower() in _EXT
                          and not x.name.startswith("."))
            if not hits:
                raise PhevcalError(f"no log files in the directory (looked for {sorted(set(_EXT))})", file=p,
                                   fix="pass the log files themselves, or --format for other extensions")
            out += hits
        else:
            out.append(p)
    return out


def ingest(paths, name: str, *, fmt: str | None = None, mapping: str | Path | None = None, rate_hz: float = 10.0,
           for_stages=(), skip_bad: bool = False, max_gap_s: float = DEFAULT_MAX_GAP_S,
           spike_max_samples: int = DEFAULT_SPIKE_MAX_SAMPLES, fuel_density_gpl: float | None = None,
           progress=None) -> IngestResult:
    t_start = time.perf_counter()
    say = progress or (lambda msg: None)
    paths = expand_inputs(paths)
    if not paths:
        raise PhevcalError("no input files", fix="pass one or more log files: phevcal ingest a.txt b.mf4 --name NAME")
    if not _NAME_RE.match(name or ""):
        raise PhevcalError(f"'{name}' is not a dataset name", channel="--name",
                           fix="use letters, digits, '_', '-', '.'")
    if not (0 < rate_hz <= 1000):
        raise PhevcalError(f"--rate-hz {rate_hz:g} is out of range", channel="--rate-hz", fix="use 0 < rate <= 1000, e.g. 10")
    if not (max_gap_s > 0):
        raise PhevcalError(f"--max-gap-s {max_gap_s:g} must be > 0", channel="--max-gap-s", fix="e.g. 5")
    required = required_channels(for_stages)
    user_map = load_mapping(mapping) if mapping is not None else None
    # -- plan: formats, test ids, source hashes
    plan = []
    seen: dict[str, Path] = {}
    for p in paths:
        if not p.is_file():
            raise PhevcalError("no such file", file=p, fix="check the path")
        f = detect_format(p, fmt)
        tid = test_id_for(p)
        if tid in seen:
            raise PhevcalError(f"two input files give the same test id '{tid}' ({seen[tid]} and {p})", file=p,
                               fix="rename one of the files (the test id is the file name without extension)")
        seen[tid] = p
        m: Mapping = layered(user_map, f)
        plan.append({"path": p, "fmt": f, "id": tid, "mapping": m, "sha256": sha256_file(p),
                     "size_bytes": p.stat().st_size})
    maps = {id(x["mapping"]): x["mapping"] for x in plan}
    dens_from_map = {m.fuel_density_gpl for m in maps.values() if m.fuel_density_gpl is not None}
    if fuel_density_gpl is not None:
        if not (500.0 <= float(fuel_density_gpl) <= 1000.0):
            raise PhevcalError(f"--fuel-density-gpl {fuel_density_gpl:g} is not a liquid fuel density in g/L",
                               channel="--fuel-density-gpl", fix="gasoline is about 745 g/L, diesel about 835 g/L")
        density, dens_src = float(fuel_density_gpl), "--fuel-density-gpl"
    elif len(dens_from_map) == 1:
        density, dens_src = dens_from_map.pop(), "mapping file"
    elif len(dens_from_map) > 1:
        raise PhevcalError("the mapping files state different fuel densities", channel="fuel_density_gpl",
                           fix="pass --fuel-density-gpl")
    else:
        density, dens_src = U.GASOLINE_DENSITY_GPL, FUEL_DENSITY_SOURCE
    params = {"rate_hz": float(rate_hz), "for": sorted(set(for_stages or ())), "required": sorted(required), "skip_bad": bool(skip_bad),
              "max_gap_s": float(max_gap_s), "spike_max_samples": int(spike_max_samples),
              "fuel_density_gpl": density, "format": fmt,
              "mapping": None if user_map is None else user_map.describe()}
    hash_params = {k: v for k, v in params.items() if k not in ("skip_bad", "mapping", "format")}

    def dataset_hash(items) -> str:
        return sha256_json({"format": FORMAT, "format_version": FORMAT_VERSION, "params": hash_params,
                            "resample": RS.METHOD,
                            "tests": sorted([{"id": x["id"], "sha256": x["sha256"], "format": x["fmt"],
                                              "mapping_sha256": x["mapping"].sha256} for x in items],
                                            key=lambda r: r["id"])})

    sources = [{"path": str(x["path"]), "sha256": x["sha256"], "test_id": x["id"]} for x in plan]
    metrics = {"bytes_in": float(sum(x["size_bytes"] for x in plan)), "n_files": float(len(plan))}
    h_all = dataset_hash(plan)
    existing = _existing_with_hash(name, h_all)
    if existing is not None:
        say(f"identical inputs: dataset {name}@{existing.name} (hash {h_all[:12]}) already exists; nothing written")
        ds = Dataset(existing)
        metrics.update(reused=1.0, n_tests=float(len(ds.tests)), n_rejected=0.0,
                       seconds=time.perf_counter() - t_start)
        return IngestResult(ds.manifest, existing, True, [], sources, metrics)

    accepted, rejected, records, rows_total = [], [], [], 0
    channel_units: dict[str, str] = {}
    with _staging(name) as tmp:
        for i, x in enumerate(plan):
            say(f"[{i + 1}/{len(plan)}] {x['path']}")
            problems: list[Issue] = []
            try:
                raw = read_log(x["path"], x["fmt"])
                mapped = apply_mapping(raw, x["mapping"], fuel_density_gpl=density)
                cols, problems = validate(mapped.columns, required, max_gap_s=max_gap_s,
                                          spike_max_samples=spike_max_samples)
            except PhevcalError as e:
                rejected.append({"file": str(x["path"]), "test_id": x["id"],
                                 "problems": [{"severity": "error", "check": "read", "message": e.message,
                                               **({"channel": e.channel} if e.channel else {}),
                                               **({"rows": e.rows} if e.rows else {}),
                                               **({"fix": e.fix} if e.fix else {})}],
                                 "line": str(e) if e.file else str(PhevcalError(e.message, file=x["path"],
                                                                                channel=e.channel, rows=e.rows,
                                                                                fix=e.fix))})
                continue
            errors = [p for p in problems if p.severity == "error"]
            if errors:
                rejected.append({"file": str(x["path"]), "test_id": x["id"],
                                 "problems": [p.to_dict() for p in errors],
                                 "line": errors[0].line(x["path"])
                                 + (f" [+{len(errors) - 1} more problem(s) in this file]" if len(errors) > 1 else "")})
                continue
            src_rows = len(cols["time_s"])
            del raw
            res, rs_info = RS.resample(cols, rate_hz)
            del cols
            rec_cycle = recognise(res["time_s"], res["veh_speed_mps"])
            summ = _summary(res, density)
            fname = f"{x['id']}.parquet"
            _write_parquet(res, tmp / fname, {"test_id": x["id"], "source_sha256": x["sha256"]})
            warnings = [p.to_dict() for p in problems if p.severity == "warning"]
            warnings += [{"severity": "warning", "check": "read", "message": n} for n in mapped.notes]
            if mapped.unmapped:
                warnings.append({"severity": "warning", "check": "mapping",
                                 "message": f"{len(mapped.unmapped)} source channel(s) not mapped, not in the "
                                            f"dataset: {mapped.unmapped[:20]}"})
            chans = [c for c in CHANNELS if c in res]
            for c in chans:
                channel_units[c] = CHANNELS[c].unit
            n_rows = len(res["time_s"])
            rows_total += src_rows
            records.append({
                "id": x["id"], "file": fname, "sha256": sha256_file(tmp / fname), "n_rows": n_rows,
                "rate_hz": float(rate_hz), **summ,
                "cycle": rec_cycle["cycle"], "repetitions": rec_cycle["repetitions"], "cycle_match": rec_cycle,
                "declared": _declared(mapped.meta),
                "channels": chans, "unmapped_channels": mapped.unmapped,
                "source": {"path": str(x["path"]), "sha256": x["sha256"], "size_bytes": x["size_bytes"],
                           "format": x["fmt"], "rows": src_rows, "mapping": x["mapping"].describe(),
                           "channels": {c: {"name": mapped.source_names[c], "unit": mapped.source_units[c]}
                                        for c in chans},
                           "resample": rs_info, "metadata_keys": sorted(mapped.meta)},
                "warnings": warnings,
            })
            accepted.append(x)
            del res
        if rejected and not skip_bad:
            n_prob = sum(len(r["problems"]) for r in rejected)
            more = f" [{n_prob} problem(s) in {len(rejected)} file(s); nothing written]" if n_prob > 1 else \
                " [nothing written]"
            first = rejected[0]
            raise IngestError(first["line"] + more, report=rejected)
        if not accepted:
            raise IngestError(f"no file passed validation ({len(rejected)} rejected): {rejected[0]['line']}",
                              report=rejected)
        h = dataset_hash(accepted)
        # Publish under a lock, so that two ingests of the same inputs at once make one version, and
        # two of different inputs make two (never one overwriting the other).
        with _name_lock(name):
            existing = _existing_with_hash(name, h)
            if existing is not None:
                ds = Dataset(existing)
                metrics.update(reused=1.0, n_tests=float(len(ds.tests)), n_rejected=float(len(rejected)),
                               seconds=time.perf_counter() - t_start)
                return IngestResult(ds.manifest, existing, True, rejected, sources, metrics)
            target = refs.next_version_dir("datasets", name)
            version = int(target.name[1:])
            manifest = {
                "format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "version": version,
                "ref": f"{name}@v{version}", "hash": h,
                "created_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "rate_hz": float(rate_hz), "resample": {"rate_hz": float(rate_hz), "method": RS.METHOD},
                "fuel_density_gpl": density, "fuel_density_source": dens_src,
                "params": params, "channel_units": {c: channel_units[c] for c in CHANNELS if c in channel_units},
                "tests": records, "rejected": rejected,
            }
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, allow_nan=False))
            os.rename(tmp, target)  # atomic on one file system; target does not exist (we hold the lock)
    metrics.update(reused=0.0, n_tests=float(len(records)), n_rejected=float(len(rejected)),
                   rows_in=float(rows_total), seconds=time.perf_counter() - t_start)
    return IngestResult(manifest, target, False, rejected, sources, metrics)
