"""Datasets on disk and the loader API the later stages use.

``artifacts/datasets/<name>/v<N>/`` holds ``manifest.json`` and one zstd Parquet file per test
(canonical channels at the dataset's rate; each field's metadata carries its ``unit``).

>>> from phevcal.ingest.dataset import load_dataset
>>> ds = load_dataset("camry")            # or "camry@v2", "camry@2", or a directory path
>>> ds.name, ds.version, ds.hash, ds.path
>>> ds.tests                              # test ids, in manifest order
>>> df = ds.frame(ds.tests[0])            # pandas DataFrame, columns = canonical channels
>>> ds.test(ds.tests[0])["cycle"]         # that test's manifest record
"""

from __future__ import annotations

import json
from pathlib import Path

from phevcal import refs
from phevcal.errors import PhevcalError

MANIFEST = "manifest.json"
FORMAT = "phevcal-dataset"
FORMAT_VERSION = 1


class Dataset:
    def __init__(self, path: Path):
        self.path = Path(path)
        mf = self.path / MANIFEST
        if not mf.is_file():
            raise PhevcalError("not a dataset directory (no manifest.json)", file=self.path,
                               fix="pass a dataset name, NAME@VERSION, or a directory written by 'phevcal ingest'")
        try:
            self.manifest = json.loads(mf.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise PhevcalError(f"manifest.json is not valid JSON ({e})", file=mf,
                               fix="re-ingest the dataset; manifests are written by 'phevcal ingest'") from None
        if self.manifest.get("format") != FORMAT:
            raise PhevcalError("manifest.json is not a phevcal dataset manifest", file=mf,
                               fix="re-ingest the dataset with 'phevcal ingest'")
        self._by_id = {t["id"]: t for t in self.manifest["tests"]}

    name = property(lambda self: self.manifest["name"])
    version = property(lambda self: self.manifest["version"])
    hash = property(lambda self: self.manifest["hash"])
    rate_hz = property(lambda self: self.manifest["rate_hz"])

    @property
    def ref(self) -> str:
        return f"{self.name}@v{self.version}"

    @property
    def tests(self) -> list[str]:
        return [t["id"] for t in self.manifest["tests"]]

    def test(self, test_id: str) -> dict:
        try:
            return self._by_id[test_id]
        except KeyError:
            raise PhevcalError(f"no test '{test_id}' in dataset {self.ref}", file=self.path,
                               fix=f"use one of {self.tests}") from None

    def frame(self, test_id: str, columns=None):
        """The test's canonical channels as a pandas DataFrame (``time_s`` first)."""
        import pandas as pd

        rec = self.test(test_id)
        return pd.read_parquet(self.path / rec["file"], columns=columns)

    def frames(self):
        for tid in self.tests:
            yield tid, self.frame(tid)

    def __repr__(self) -> str:
        return f"Dataset({self.ref}, {len(self.tests)} tests, {self.path})"


def load_dataset(ref) -> Dataset:
    """``ref``: ``NAME`` (latest version), ``NAME@VERSION`` or a path (phevcal.refs)."""
    p = Path(ref)
    if p.is_dir():
        return Dataset(p)
    return Dataset(refs.resolve("datasets", str(ref)))


def list_datasets() -> list[dict]:
    """Every version of every dataset under the artifacts root, as short records."""
    root = refs.kind_root("datasets")
    out = []
    if not root.is_dir():
        return out
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for v in refs.versions("datasets", d.name):
            try:
                ds = Dataset(d / f"v{v}")
            except PhevcalError:
                continue
            m = ds.manifest
            out.append({"name": ds.name, "version": ds.version, "ref": ds.ref, "hash": ds.hash,
                        "n_tests": len(ds.tests), "rate_hz": m["rate_hz"], "created_at": m.get("created_at"),
                        "path": str(ds.path)})
    return out
