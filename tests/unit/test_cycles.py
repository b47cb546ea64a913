"""Drive cycles: lengths and distances from phevcal/cycles/data/README.md, FTP-75, user CSVs."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app
from phevcal.cycles import list_cycles, load_cycle
from phevcal.errors import PhevcalError

# (name, samples, distance_km) as stated in phevcal/cycles/data/README.md
README_TABLE = [("nedc", 1180, 11.013), ("wltc", 1801, 23.266), ("udds", 1370, 11.990),
                ("hwfet", 766, 16.507), ("us06", 601, 12.888)]


@pytest.mark.parametrize("name,samples,dist_km", README_TABLE)
def test_builtin_lengths_and_distances(name, samples, dist_km):
    c = load_cycle(name)
    assert c.n_samples == samples
    assert c.duration_s == samples - 1
    assert c.distance_km == pytest.approx(dist_km, abs=0.002)
    assert np.all(np.diff(c.time_s) == 1.0)


def test_aliases_and_case():
    assert load_cycle("WLTC3b").n_samples == load_cycle("wltc").n_samples


def test_ftp75_built_from_udds():
    u, f = load_cycle("udds"), load_cycle("ftp75")
    # 1370 UDDS samples + 600 s soak + 505 s hot phase -> 2474 s, the regulation total
    assert f.duration_s == 1369 + 600 + 505
    soak = (f.time_s > 1369) & (f.time_s <= 1969)
    assert soak.sum() == 600 and np.all(f.speed_mps[soak] == 0)
    np.testing.assert_array_equal(f.speed_mps[f.time_s >= 1969], u.speed_mps[:506])
    # distance = UDDS + its first 505 s (regulation: about 17.77 km)
    first505 = np.trapezoid(u.speed_mps[:506], u.time_s[:506]) / 1000
    assert f.distance_km == pytest.approx(u.distance_km + first505, rel=1e-9)
    assert f.distance_km == pytest.approx(17.77, abs=0.02)


def test_resample():
    c = load_cycle("nedc")
    r = c.resample(0.1)
    assert r.n_samples == 11791
    assert r.distance_km == pytest.approx(c.distance_km, rel=1e-3)
    np.testing.assert_allclose(r.speed_mps[::10], c.speed_mps)
    with pytest.raises(PhevcalError):
        c.resample(0)


def _write(tmp_path, text, name="c.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_user_csv_ok(tmp_path):
    p = _write(tmp_path, "time_s,speed_mps\n0,0\n1,2\n2,4\n3,0\n")
    c = load_cycle(p)
    assert c.name == "c" and c.n_samples == 4
    assert c.distance_km == pytest.approx((1 + 3 + 2) / 1000)


@pytest.mark.parametrize("text,channel,row", [
    ("time_s,speed_mps\n0,0\n2,1\n1,1\n", "time_s", "row 4"),
    ("time_s,speed_mps\n0,0\n1,-1\n2,1\n", "speed_mps", "row 3"),
    ("time_s,speed_mps\n0,0\n1,nan\n2,1\n", "speed_mps", "row 3"),
    ("t,v\n0,0\n1,1\n", "time_s", None),
    ("time_s,speed_mps\n0,0\n1,abc\n", "speed_mps", "row 3"),
    ("time_s,speed_mps\n0,0\n1,200\n", "speed_mps", "row 3"),
])
def test_user_csv_bad(tmp_path, text, channel, row):
    p = _write(tmp_path, text)
    with pytest.raises(PhevcalError) as ei:
        load_cycle(p)
    e = ei.value
    assert e.channel == channel and e.file == str(p) and e.fix
    if row:
        assert e.rows == row
    assert "\n" not in str(e)


def test_unknown_name():
    with pytest.raises(PhevcalError, match="unknown cycle"):
        load_cycle("no_such_cycle")


def test_cli_cycles_json():
    r = CliRunner().invoke(app, ["cycles", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert [c["name"] for c in d["cycles"]] == list_cycles()
    w = next(c for c in d["cycles"] if c["name"] == "wltc")
    assert w["samples"] == 1801 and w["distance_km"] == pytest.approx(23.266, abs=0.002)


def test_cli_cycles_bad_file(tmp_path):
    p = _write(tmp_path, "time_s,speed_mps\n0,0\n0,1\n")
    r = CliRunner().invoke(app, ["cycles", str(p)])
    assert r.exit_code != 0
    assert "time_s" in r.output and "fix" in r.output


def test_a_measured_log_is_a_speed_trace(tmp_path):
    """A dyno log (canonical channels: time_s, veh_speed_mps, ...), as Parquet or CSV, drives like a cycle."""
    import pandas as pd
    df = pd.DataFrame({"time_s": [10.0, 10.5, 11.0, 11.5], "veh_speed_mps": [-0.01, 1.0, 2.0, 0.0],
                       "fuel_rate_gps": [0.0, 0.1, 0.2, 0.0]})
    pq_path = tmp_path / "log.parquet"
    df.to_parquet(pq_path)
    c = load_cycle(pq_path)
    assert c.n_samples == 4 and c.time_s[0] == 0.0
    assert c.distance_km == pytest.approx((0.25 + 0.75 + 0.5) / 1000)
    assert c.speed_mps[0] == 0.0 and c.meta["negative_speed_samples_set_to_zero"] == 1   # standstill noise, counted
    csv_path = tmp_path / "log.csv"
    df.to_csv(csv_path, index=False)
    assert load_cycle(csv_path).distance_km == pytest.approx(c.distance_km)
    # a speed far below zero is not noise: still an error with its rows
    df.assign(veh_speed_mps=[0.0, -1.0, 2.0, 0.0]).to_parquet(tmp_path / "neg.parquet")
    with pytest.raises(PhevcalError) as ei:
        load_cycle(tmp_path / "neg.parquet")
    assert ei.value.rows == "row 3"
    # no speed channel in the log: named, not a traceback
    df.drop(columns="veh_speed_mps").to_parquet(tmp_path / "nospeed.parquet")
    with pytest.raises(PhevcalError) as ei:
        load_cycle(tmp_path / "nospeed.parquet")
    assert ei.value.channel == "speed_mps" and ei.value.fix


def test_a_binary_file_that_is_not_parquet_is_a_clear_error(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"\x89\xff\xfe\x00binary")
    with pytest.raises(PhevcalError) as ei:
        load_cycle(p)
    assert ei.value.file == str(p) and "Parquet" in ei.value.fix
    r = CliRunner().invoke(app, ["cycles", str(p)])
    assert r.exit_code != 0 and "Traceback" not in r.output and "error" in r.output
