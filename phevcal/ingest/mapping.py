"""Channel mapping: a source's names and units -> the canonical channels of ``phevcal.schema``.

A mapping is a small TOML file (``--mapping``)::

    name = "co2mpas"                  # optional, for the manifest
    time = "times"                    # the source's time channel (default: a column named time/t/...)
    fuel_density_gpl = 745.0          # optional: density for volumetric fuel flow (cm^3/s, L/h)
    passthrough_canonical = true      # default true: canonical names map to themselves
    [channels]
    times = { to = "time_s", unit = "s" }
    velocities = { to = "veh_speed_mps", unit = "km/h" }
    engine_speeds_out = "eng_speed_rpm"          # unit from the file's header / metadata
    bat_i = { to = "bat_current_a", unit = "A", scale = -1 }   # the source counts charging as positive

The unit of a source channel is, in order: the mapping's ``unit``, the unit the file states
(``Name[unit]`` header, Parquet ``unit`` metadata, MDF channel unit), and for a canonical
name that states none, the unit its name carries. Anything else is an error, never a silent
pass-through. Built-in mappings: ``d3`` (Argonne D3 exports) and ``canonical`` (phevcal's own logs).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal import units as U
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_bytes
from phevcal.ingest.readers import RawLog
from phevcal.schema import CHANNELS

BUILTIN_DIR = Path(__file__).resolve().parent / "mappings"
BUILTIN = ("d3", "canonical")
_KEYS = {"name", "time", "fuel_density_gpl", "passthrough_canonical", "channels", "description", "source"}


@dataclass(frozen=True)
class ChannelRule:
    source: str
    target: str
    unit: str | None = None
    scale: float = 1.0  # applied after the unit conversion: -1 flips a sign convention


@dataclass
class Mapping:
    name: str
    rules: list[ChannelRule] = field(default_factory=list)
    time: str | None = None
    fuel_density_gpl: float | None = None
    passthrough_canonical: bool = True
    path: str | None = None
    sha256: str = ""

    def describe(self) -> dict:
        return {"name": self.name, "path": self.path, "sha256": self.sha256}


def load_mapping(spec: str | Path) -> Mapping:
    """``spec``: a built-in name (``d3``, ``canonical``) or a path to a TOML mapping file."""
    p = Path(spec)
    builtin = str(spec) in BUILTIN and not p.exists()
    if builtin:
        p = BUILTIN_DIR / f"{spec}.toml"
    if not p.is_file():
        raise PhevcalError("no such mapping file", file=p, fix=f"pass a TOML file or one of {list(BUILTIN)}")
    raw = p.read_bytes()
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise PhevcalError(f"not valid TOML: {e}", file=p, fix="check the mapping file's syntax") from None
    extra = set(doc) - _KEYS
    if extra:
        raise PhevcalError(f"unknown keys {sorted(extra)}", file=p, channel=sorted(extra)[0],
                           fix=f"allowed top-level keys: {sorted(_KEYS)}")
    rules = []
    for src, spec_ in (doc.get("channels") or {}).items():
        scale = 1.0
        if isinstance(spec_, str):
            tgt, unit = spec_, None
        elif isinstance(spec_, dict):
            bad = set(spec_) - {"to", "unit", "scale"}
            if bad or "to" not in spec_:
                raise PhevcalError(f"channel entry needs 'to' (optional 'unit', 'scale'), got keys {sorted(spec_)}",
                                   file=p, channel=src, fix='write  name = { to = "veh_speed_mps", unit = "km/h" }')
            tgt, unit = spec_["to"], spec_.get("unit")
            scale = spec_.get("scale", 1.0)
            if not isinstance(scale, (int, float)) or isinstance(scale, bool) or scale == 0:
                raise PhevcalError(f"scale = {scale!r} must be a non-zero number", file=p, channel=src,
                                   fix="use scale = -1 to flip a sign convention (e.g. battery current)")
        else:
            raise PhevcalError("channel entry must be a canonical name or a table", file=p, channel=src,
                               fix='write  name = "veh_speed_mps"  or  name = { to = "...", unit = "..." }')
        if tgt not in CHANNELS:
            raise PhevcalError(f"maps to '{tgt}', which is not a canonical channel", file=p, channel=src,
                               fix="use a name from docs/CHANNELS.md (phevcal.schema.CHANNELS)")
        if unit is not None:  # a unit the mapping states must be convertible now, not at ingest time
            try:
                U.conversion(unit, CHANNELS[tgt].unit)
            except PhevcalError as e:
                raise PhevcalError(e.message, file=p, channel=src, fix=e.fix) from None
        rules.append(ChannelRule(src, tgt, unit, float(scale)))
    dens = doc.get("fuel_density_gpl")
    if dens is not None and not (isinstance(dens, (int, float)) and 500 <= dens <= 1000):
        raise PhevcalError(f"fuel_density_gpl = {dens!r} is not a liquid fuel density in g/L", file=p,
                           channel="fuel_density_gpl", fix="gasoline is about 745 g/L, diesel about 835 g/L")
    return Mapping(name=str(doc.get("name") or (spec if builtin else p.stem)), rules=rules, time=doc.get("time"),
                   fuel_density_gpl=None if dens is None else float(dens),
                   passthrough_canonical=bool(doc.get("passthrough_canonical", True)),
                   path=None if builtin else str(p), sha256=sha256_bytes(raw))


def default_mapping_for(fmt: str) -> str:
    return "d3" if fmt == "d3" else "canonical"


def layered(user: Mapping | None, fmt: str) -> Mapping:
    """The mapping used for a file of format ``fmt``: the user's ``--mapping`` rules first, then the
    built-in mapping of the format (so one command can ingest D3 and MDF files together)."""
    base = load_mapping(default_mapping_for(fmt))
    if user is None:
        return base
    return Mapping(name=f"{user.name}+{base.name}", rules=user.rules + base.rules, time=user.time or base.time,
                   fuel_density_gpl=user.fuel_density_gpl if user.fuel_density_gpl is not None else base.fuel_density_gpl,
                   passthrough_canonical=user.passthrough_canonical, path=user.path,
                   sha256=sha256_bytes((user.sha256 + base.sha256).encode()))


@dataclass
class Mapped:
    """A log in canonical names and units (still at the source's rate)."""

    columns: dict[str, np.ndarray]
    source_names: dict[str, str]  # canonical -> source name
    source_units: dict[str, str | None]  # canonical -> unit the source had
    unmapped: list[str]
    notes: list[str]
    meta: dict = field(default_factory=dict)


def apply_mapping(raw: RawLog, mapping: Mapping, *, fuel_density_gpl: float) -> Mapped:
    """Rename and convert ``raw``'s channels. Raises PhevcalError for an unknown unit or a clash."""
    by_target: dict[str, tuple[str, str | None, float]] = {}
    used: set[str] = set()
    notes = list(raw.notes)
    # INCA/MDF labels carry a device suffix ("nmot_w\\ETKC:1"): a mapping may name them without it
    short = {}
    for n in raw.columns:
        if "\\" in n:
            short.setdefault(n.split("\\", 1)[0], n)
    for r in mapping.rules:
        src = r.source if r.source in raw.columns else short.get(r.source)
        if src is not None and r.target not in by_target and src not in used:
            by_target[r.target] = (src, r.unit, r.scale)
            used.add(src)
    if mapping.passthrough_canonical:
        for n in raw.columns:
            if n in CHANNELS and n not in used:
                if n in by_target:
                    raise PhevcalError(f"both '{by_target[n][0]}' (mapped) and '{n}' (canonical name) would "
                                       f"become '{n}'", file=raw.path, channel=n,
                                       fix="drop one of them from the file or from the mapping")
                by_target[n] = (n, None, 1.0)
                used.add(n)
    # the time channel
    if "time_s" not in by_target:
        tsrc = mapping.time if mapping.time in raw.columns else raw.time
        if tsrc is None or tsrc not in raw.columns:
            raise PhevcalError(f"no time channel (looked for {mapping.time or 'time_s/time/t'}; the file has "
                               f"{list(raw.columns)[:8]})", file=raw.path, channel="time_s",
                               fix="name the time column in a --mapping file: time = \"<column>\"")
        by_target["time_s"] = (tsrc, None, 1.0)
        used.add(tsrc)
    cols, src_names, src_units = {}, {}, {}
    for tgt, (src, unit_override, extra_scale) in by_target.items():
        unit = unit_override if unit_override is not None else raw.units.get(src)
        canon_unit = CHANNELS[tgt].unit
        if unit is None:
            if src == tgt:
                unit = canon_unit  # the canonical name carries its unit
            else:
                raise PhevcalError(f"no unit known for '{src}' (mapped to {tgt}, which is in {canon_unit})",
                                   file=raw.path, channel=src,
                                   fix=f"state it in the --mapping file: {src} = {{ to = \"{tgt}\", unit = \"...\" }}")
        try:
            scale, offset = U.conversion(unit, canon_unit, fuel_density_gpl=fuel_density_gpl)
        except PhevcalError as e:
            raise PhevcalError(e.message, file=raw.path, channel=src, fix=e.fix) from None
        v = raw.columns[src]
        cols[tgt] = v if (scale == 1 and offset == 0) else v * scale + offset
        if extra_scale != 1.0:
            cols[tgt] = cols[tgt] * extra_scale
        src_names[tgt] = src
        src_units[tgt] = unit
    unmapped = [n for n in raw.columns if n not in used]
    return Mapped(cols, src_names, src_units, unmapped, notes, raw.meta)
