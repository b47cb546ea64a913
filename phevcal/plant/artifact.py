"""The versioned hybrid plant artifact: ``artifacts/plants/<name>/v<N>/``.

Layout (every file listed with its sha256 in ``manifest.json``)::

    manifest.json              format, name, version, created, content_hash, files{path: sha256}
    physics/vehicle.json       the vehicle parameter set (VehicleParams.to_dict()), as data
    physics/calibration.json   calibrated parameters + uncertainty + error before/after (optional)
    physics/plant.json         plant settings (dt_s; coolant_heat, see phevcal.plant.hybrid)
    effects.json               declared effects (phevcal.physics.declared JSON descriptions)
    residual/<target>/...      one directory per residual model: spec.json (features, M, family),
                               model.json (hyperparameters, scaler), weights.pt | model.skops
    metrics.json               the Table 2 comparison and anything else measured
    lineage.json               dataset hash, feature-selection run, fit run, code version, parent plant

Rules: a version is written to a temporary directory and renamed (never half-written), never
overwritten (a new version instead; identical content returns the existing version), and its files
are made read-only. Loading checks the manifest's hashes of every file -- and that there is no
file the manifest does not list -- BEFORE any other file is read; loading executes no code from
the artifact (JSON, torch ``weights_only=True``, skops with an allow-list).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import stat
import subprocess
from pathlib import Path

from phevcal import refs
from phevcal.atomic import atomic_dir
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_file, sha256_json

FORMAT = "phevcal-plant/1"
TARGETS = ("coolant", "fuel")


def _code_version() -> str:
    import phevcal
    v = getattr(phevcal, "__version__", "0")
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(phevcal.__file__).parent, timeout=5).stdout.strip()
    except Exception:  # pragma: no cover
        rev = ""
    return f"{v}+{rev}" if rev else str(v)


def _vehicle_dict(vehicle) -> dict:
    if isinstance(vehicle, dict):
        return vehicle
    if hasattr(vehicle, "to_dict"):
        return vehicle.to_dict()
    raise TypeError("vehicle must be a VehicleParams or a dict")


def _listing(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "manifest.json":
            out[p.relative_to(root).as_posix()] = sha256_file(p)
    return out


def _content_digest(p: Path) -> str:
    import zipfile
    if p.suffix in (".skops", ".pt") and zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            # member names hold object ids (skops) or the archive name (torch): hash the contents;
            # skops' schema.json only repeats those ids and the hyperparameters of model.json
            return sha256_json(sorted(i.CRC for i in z.infolist() if not i.filename.endswith("schema.json")))
    return sha256_file(p)


def save_plant(name: str, vehicle, *, effects=(), residuals: dict | None = None,
               calibration: dict | None = None, metrics: dict | None = None,
               lineage: dict | None = None, dt_s: float = 1.0, settings: dict | None = None) -> dict:
    """Write a new plant version; return ``{"name", "version", "path", "content_hash", "reused"}``.

    ``vehicle``: VehicleParams or its dict. ``effects``: DeclaredEffect objects or their dicts.
    ``residuals``: ``{"coolant": ResidualModel, "fuel": ResidualModel}`` (either may be absent).
    """
    import re
    if not re.match(r"^[A-Za-z0-9_.\-]+$", name or ""):
        raise PhevcalError(f"'{name}' is not a valid plant name", fix="use letters, digits, '_', '-', '.'")
    residuals = residuals or {}
    for t in residuals:
        if t not in TARGETS:
            raise PhevcalError(f"unknown residual target '{t}'", fix=f"use {TARGETS}")
    eff = [e.to_dict() if hasattr(e, "to_dict") else dict(e) for e in effects]
    lineage = dict(lineage or {})
    lineage.setdefault("code_version", _code_version())
    root = refs.kind_root("plants") / name
    root.mkdir(parents=True, exist_ok=True)
    staging = root / f".staging-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        (staging / "physics").mkdir(parents=True)
        (staging / "physics" / "vehicle.json").write_text(json.dumps(_vehicle_dict(vehicle), indent=2,
                                                                     sort_keys=True, default=str))
        (staging / "physics" / "plant.json").write_text(json.dumps({"dt_s": float(dt_s), **(settings or {})},
                                                                              indent=2))
        if calibration is not None:
            (staging / "physics" / "calibration.json").write_text(json.dumps(calibration, indent=2,
                                                                             default=str))
        (staging / "effects.json").write_text(json.dumps(eff, indent=2))
        for t, rm in residuals.items():
            rm.save(staging / "residual" / t)
        (staging / "metrics.json").write_text(json.dumps(metrics or {}, indent=2, default=str))
        (staging / "lineage.json").write_text(json.dumps(lineage, indent=2, default=str))
        files = _listing(staging)
        # content hash: what the files hold (zip members, not their timestamps), lineage excluded
        content_hash = sha256_json({k: _content_digest(staging / k) for k in files if k != "lineage.json"})
        vs = refs.versions("plants", name)
        if vs:
            last = root / f"v{vs[-1]}"
            try:
                m = json.loads((last / "manifest.json").read_text())
                if m.get("content_hash") == content_hash:
                    return {"name": name, "version": f"v{vs[-1]}", "path": str(last),
                            "content_hash": content_hash, "reused": True}
            except (OSError, ValueError):
                pass
        target = refs.next_version_dir("plants", name)
        manifest = {"format": FORMAT, "name": name, "version": target.name,
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                    "content_hash": content_hash, "targets": sorted(residuals),
                    "files": files}
        with atomic_dir(target) as tmp:
            shutil.copytree(staging, tmp, dirs_exist_ok=True)
            (Path(tmp) / "manifest.json").write_text(json.dumps(manifest, indent=2))
            for p in Path(tmp).rglob("*"):
                if p.is_file():
                    p.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {"name": name, "version": target.name, "path": str(target), "content_hash": content_hash,
            "reused": False}


def verify_plant(path) -> dict:
    """Check the manifest's hashes (and that no unlisted file exists); return the manifest."""
    d = Path(path)
    mpath = d / "manifest.json"
    if not mpath.is_file():
        raise PhevcalError("not a plant artifact: manifest.json is missing", file=d,
                           fix="pass a plant NAME, NAME@VERSION or a plant version directory")
    try:
        manifest = json.loads(mpath.read_text())
    except ValueError as e:
        raise PhevcalError(f"manifest.json is not valid JSON ({e})", file=mpath,
                           fix="the plant was damaged; re-create it") from None
    if manifest.get("format") != FORMAT or not isinstance(manifest.get("files"), dict):
        raise PhevcalError(f"unknown plant format {manifest.get('format')!r}", file=mpath,
                           fix=f"expected {FORMAT}; re-create the plant with this phevcal")
    listed = manifest["files"]
    for rel, h in listed.items():
        p = d / rel
        if ".." in Path(rel).parts or Path(rel).is_absolute():
            raise PhevcalError(f"manifest lists a path outside the plant: {rel}", file=mpath,
                               fix="the plant was tampered with; do not use it")
        if not p.is_file():
            raise PhevcalError(f"file listed in the manifest is missing: {rel}", file=d,
                               fix="the plant was damaged or tampered with; re-create it")
        if sha256_file(p) != h:
            raise PhevcalError(f"hash mismatch: {rel} was changed after the plant was written "
                               "(tampered plant)", file=p,
                               fix="do not use this plant; re-create it or copy it again from its source")
    extra = [r for r in _listing(d) if r not in listed]
    if extra:
        raise PhevcalError(f"files not listed in the manifest: {extra} (tampered plant)", file=d,
                           fix="remove them or re-create the plant")
    return manifest


# Schema migration of the stored vehicle parameters: fields the vehicle schema gained after plants
# were written. Each: (dotted path under "spec", default -- a value, or a function of the stored spec
# that reproduces how the plant behaved before the field existed --, why that default).
VEHICLE_MIGRATIONS = (
    ("engine.thermal.exhaust_cooldown_tau_s", lambda spec: spec["engine"]["thermal"]["exhaust_temp_tau_s"],
     "before this field the exhaust cooled with exhaust_temp_tau_s while the engine was off"),
    ("engine.fuel_map_scale", 1.0, "before this field the fuel map was used unscaled"),
    ("engine.thermal.coolant_sensor_tau_s", 0.0, "before this field the model had no coolant sensor lag"),
)


def migrate_vehicle(vehicle: dict) -> tuple[dict, list[dict]]:
    """Fill fields a stored vehicle dict predates (see VEHICLE_MIGRATIONS); return (dict, applied).

    The stored files are not changed (their hashes stay valid); what was filled is returned so
    the loaded plant can say so (``info["migrations"]``). A field present is never touched.
    """
    import copy
    out = copy.deepcopy(vehicle)
    spec = out.get("spec") if isinstance(out.get("spec"), dict) else None
    applied = []
    if spec is None:
        return out, applied
    for path, default, why in VEHICLE_MIGRATIONS:
        *parents, leaf = path.split(".")
        node = spec
        for k in parents:
            node = node.get(k) if isinstance(node, dict) else None
        if not isinstance(node, dict) or leaf in node:
            continue
        value = float(default(spec) if callable(default) else default)
        node[leaf] = value
        applied.append({"field": path, "value": value, "reason": why})
    return out, applied


def read_plant(ref) -> dict:
    """Resolve, verify, then read everything but the residual weights into a dict.

    The stored vehicle parameters are migrated to the current schema (``migrate_vehicle``); the
    fields filled are listed in ``info["migrations"]`` (empty for a current plant).
    """
    d = refs.resolve("plants", str(ref))
    manifest = verify_plant(d)
    vehicle, migrations = migrate_vehicle(json.loads((d / "physics" / "vehicle.json").read_text()))
    info = {"path": str(d), "manifest": manifest, "vehicle": vehicle, "migrations": migrations,
            "plant": json.loads((d / "physics" / "plant.json").read_text()),
            "effects": json.loads((d / "effects.json").read_text()),
            "metrics": json.loads((d / "metrics.json").read_text()),
            "lineage": json.loads((d / "lineage.json").read_text())}
    cal = d / "physics" / "calibration.json"
    info["calibration"] = json.loads(cal.read_text()) if cal.is_file() else None
    info["residual_specs"] = {}
    for t in TARGETS:
        sp = d / "residual" / t / "spec.json"
        if sp.is_file():
            info["residual_specs"][t] = json.loads(sp.read_text())
    return info


def plant_vehicle(info: dict):
    """The plant's VehicleParams, with a clear error if the stored parameter set no longer validates
    (e.g. a plant written before the vehicle schema gained a field)."""
    from phevcal.vehicles import VehicleParams
    try:
        return VehicleParams.from_dict(info["vehicle"])
    except PhevcalError as e:
        m = info.get("manifest", {})
        raise PhevcalError(f"plant {m.get('name')}@{m.get('version')}: its stored vehicle parameters do not "
                           f"validate with this phevcal ({e.message})", file=Path(info["path"]) / "physics" /
                           "vehicle.json", channel=e.channel,
                           fix="re-create the plant (phevcal calibrate / plant create / fit-residual)") from None


def list_plants() -> list[dict]:
    root = refs.kind_root("plants")
    out = []
    if not root.is_dir():
        return out
    for nd in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for v in refs.versions("plants", nd.name):
            d = nd / f"v{v}"
            rec = {"name": nd.name, "version": f"v{v}", "path": str(d)}
            try:
                m = json.loads((d / "manifest.json").read_text())
                rec.update(created_utc=m.get("created_utc"), targets=m.get("targets", []),
                           content_hash=m.get("content_hash"))
            except (OSError, ValueError):
                rec["error"] = "unreadable manifest"
            out.append(rec)
    return out
