"""Tests of the shared helpers: errors, atomic writes, units, refs, CLI shell."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal import units
from phevcal.atomic import atomic_dir, atomic_path
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_json
from phevcal.refs import next_version_dir, resolve


def test_error_names_file_channel_rows_fix():
    e = PhevcalError("time goes backwards", file="a.csv", channel="time_s", rows="rows 10-12",
                     fix="sort by time")
    s = str(e)
    assert "a.csv" in s and "time_s" in s and "rows 10-12" in s and "sort by time" in s
    assert "\n" not in s


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_refuses_overwrite(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("keep")
    with pytest.raises(PhevcalError):
        with atomic_path(target) as tmp:
            tmp.write_text("new")
    assert target.read_text() == "keep"


def test_atomic_dir_renames_on_success(tmp_path):
    target = tmp_path / "d" / "v1"
    with atomic_dir(target) as tmp:
        (tmp / "x").write_text("1")
    assert (target / "x").read_text() == "1"
    with pytest.raises(PhevcalError):
        with atomic_dir(target):
            pass


@pytest.mark.parametrize("value,unit,canon,expected", [
    (60.0, "mph", "m/s", 26.8224),
    (36.0, "km/h", "m/s", 10.0),
    (212.0, "degF", "degC", 100.0),
    (300.0, "K", "degC", 26.85),
    (1.0, "bar", "kPa", 100.0),
    (10.0, "psi", "kPa", 68.94757),
    (50.0, "%", "frac", 0.5),
    (1.0, "ccps", "g/s", 0.745),
])
def test_unit_conversions(value, unit, canon, expected):
    assert units.convert(value, unit, canon) == pytest.approx(expected, rel=1e-6)


def test_rad_per_s_to_rpm():
    assert units.convert(2 * np.pi, "rad/s", "rpm") == pytest.approx(60.0)


def test_unknown_unit_is_an_error():
    with pytest.raises(PhevcalError, match="furlong"):
        units.convert(1.0, "furlong/fortnight", "m/s")


def test_sha256_json_key_order_independent():
    assert sha256_json({"a": 1, "b": 2}) == sha256_json({"b": 2, "a": 1})
    assert sha256_json({"a": 1}) != sha256_json({"a": 2})


def test_refs_resolve_latest_and_version(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path))
    for _ in range(2):
        d = next_version_dir("plants", "p")
        d.mkdir(parents=True)
        (d / "manifest.json").write_text(json.dumps({"v": d.name}))
    assert resolve("plants", "p").name == "v2"
    assert resolve("plants", "p@v1").name == "v1"
    assert resolve("plants", "p@1").name == "v1"
    with pytest.raises(PhevcalError):
        resolve("plants", "p@v9")
    with pytest.raises(PhevcalError):
        resolve("plants", "nope")


def test_cli_lists_every_command():
    from phevcal.cli.main import app
    r = CliRunner().invoke(app, ["--help"])
    assert r.exit_code == 0
    for name in ["ingest", "calibrate", "select-features", "fit-residual", "diagnose", "train-agent",
                 "evaluate", "report", "synth", "run", "demo", "export", "sil", "runs", "datasets",
                 "plant", "agents", "gc", "cycles"]:
        assert name in r.output


def test_refs_missing_name_names_the_real_list_command(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path))
    for kind, cmd in (("plants", "phevcal plant list"), ("agents", "phevcal agents list"),
                      ("datasets", "phevcal datasets list")):
        with pytest.raises(PhevcalError) as ei:
            resolve(kind, "nope")
        assert cmd in ei.value.fix
