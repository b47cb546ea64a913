"""The embedded sample dataset (raw_data/): complete, consistent with its manifest and README,
split by cycle with cold/warm starts and two ambients in every split, physically sensible."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phevcal.schema import CHANNELS
from phevcal.synth.writers import read_meta

RAW = Path(__file__).resolve().parents[2] / "raw_data"
MANIFEST = json.loads((RAW / "manifest.json").read_text())


def _make_sample():
    spec = importlib.util.spec_from_file_location("make_sample", RAW / "make_sample.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def test_manifest_matches_script_and_files():
    ms = _make_sample()
    ids = [r["test_id"] for r in MANIFEST["tests"]]
    assert ids == [t[0] for t in ms.TESTS]
    total = 0
    for r in MANIFEST["tests"]:
        p = RAW / r["file"]
        assert hashlib.sha256(p.read_bytes()).hexdigest() == r["sha256"], r["file"]
        total += p.stat().st_size
    assert total < 30e6
    assert sorted(p.name for p in RAW.glob("*.parquet")) == sorted(r["file"] for r in MANIFEST["tests"])


def test_every_split_has_cold_warm_and_two_ambients():
    by = {}
    for r in MANIFEST["tests"]:
        by.setdefault(r["split"], []).append(r)
    assert set(by) == {"train", "validate", "test"}
    cycles = {"train": {"nedc"}, "validate": {"udds", "hwfet", "us06"}, "test": {"wltc"}}
    for split, rows in by.items():
        assert len(rows) >= 4
        assert {r["cycle"] for r in rows} <= cycles[split]
        assert {r["cold_start"] for r in rows} == {True, False}
        assert len({r["ambient_temp_c"] for r in rows}) == 2


def test_readme_documents_the_planted_values():
    ms = _make_sample()
    text = (RAW / "README.md").read_text()
    kw = dict(ms.EFFECTS)
    assert f"A = **{kw['PostStartEnrichment']['amplitude_gps']} g/s**" in text
    assert f"τ = **{kw['PostStartEnrichment']['tau_s']} s**" in text
    assert f"**{kw['AccessoryLoad']['load_kw']} kW**" in text
    assert f"TRUTH_SEED = {ms.TRUTH_SEED}" in text
    # the drawn deviations in the README are those the logs record
    truth = MANIFEST["truth"]["deviations"]
    row = re.search(r"`engine.thermal.mass_kg` \| 90.0 \| ([0-9.]+)", text)
    assert row and float(row.group(1)) == pytest.approx(truth["engine.thermal.mass_kg"]["true"], abs=0.01)


@pytest.mark.parametrize("rec", MANIFEST["tests"][::3], ids=lambda r: r["test_id"])
def test_logs_are_complete_and_sensible(rec):
    p = RAW / rec["file"]
    df = pd.read_parquet(p)
    assert list(df.columns) == list(CHANNELS)
    assert not df.isna().any().any()
    assert np.allclose(np.diff(df["time_s"]), 0.1)
    meta = read_meta(p)
    assert meta["test_id"] == rec["test_id"] and meta["split"] == rec["split"]
    assert meta["truth_seed"] == MANIFEST["truth_seed"]
    assert [e.split("(")[0] for e in meta["effects"]] == ["PostStartEnrichment", "AccessoryLoad"]
    cool = df["coolant_temp_c"].to_numpy()
    assert cool[0] == pytest.approx(rec["coolant_start_c"], abs=1.0)
    assert cool.max() < 105
    if rec["cold_start"]:
        assert cool[-50:].mean() > 80.0          # warmed from ambient toward the thermostat
    assert 4.0 < rec["fuel_l_per_100km"] < 10.0
    assert abs(rec["soc_final_frac"] - rec["soc_start_frac"]) < 0.05   # charge sustaining
