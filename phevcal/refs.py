"""Artifact references: ``NAME`` (latest version), ``NAME@VERSION`` or a path.

The same rule for datasets, plants and agents, in every command. Versions are directories
``<root>/<kind>/<name>/v<N>/`` (``VERSION`` may be given as ``3`` or ``v3``).
"""

from __future__ import annotations

import re
from pathlib import Path

from phevcal.errors import PhevcalError
from phevcal.paths import artifacts_root

KINDS = ("datasets", "plants", "agents")
# the CLI command that lists each kind (`phevcal plant list`, `phevcal datasets list`, ...)
LIST_COMMAND = {"datasets": "datasets", "plants": "plant", "agents": "agents"}
_VERSION_RE = re.compile(r"^v(\d+)$")


def kind_root(kind: str) -> Path:
    if kind not in KINDS:
        raise ValueError(kind)
    return artifacts_root() / kind


def versions(kind: str, name: str) -> list[int]:
    d = kind_root(kind) / name
    if not d.is_dir():
        return []
    out = []
    for p in d.iterdir():
        m = _VERSION_RE.match(p.name)
        if m and p.is_dir():
            out.append(int(m.group(1)))
    return sorted(out)


def next_version_dir(kind: str, name: str) -> Path:
    vs = versions(kind, name)
    return kind_root(kind) / name / f"v{(vs[-1] + 1) if vs else 1}"


def resolve(kind: str, ref: str) -> Path:
    """Return the directory of the artifact ``ref`` of ``kind``, or raise PhevcalError."""
    p = Path(ref)
    if (p.is_dir() and (p / "manifest.json").exists()) or ("/" in ref and p.exists()):
        return p
    name, _, ver = ref.partition("@")
    if not re.match(r"^[A-Za-z0-9_.\-]+$", name):
        raise PhevcalError(f"'{ref}' is not a {kind[:-1]} name, NAME@VERSION or path",
                           fix="use letters, digits, '_', '-', '.' in names")
    vs = versions(kind, name)
    if not vs:
        raise PhevcalError(f"no {kind[:-1]} named '{name}' under {kind_root(kind)}",
                           fix=f"run 'phevcal {LIST_COMMAND.get(kind, kind)} list' to see what exists, or pass a path")
    if ver:
        v = int(ver[1:]) if ver.startswith("v") and ver[1:].isdigit() else (int(ver) if ver.isdigit() else None)
        if v is None or v not in vs:
            raise PhevcalError(f"{kind[:-1]} '{name}' has no version '{ver}' (has {['v%d' % x for x in vs]})",
                               fix=f"use one of NAME@v{vs[-1]} ...")
    else:
        v = vs[-1]
    return kind_root(kind) / name / f"v{v}"
