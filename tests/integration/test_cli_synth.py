"""`phevcal synth` end to end through the CLI: the done-when check and the bad-input paths.

The done-when check drives the full WLTC once with and once without a planted plug-in (same
seed): fuel economy and coolant warm-up must be physically sensible, and the plug-in's effect
must show in the difference. Kept to two WLTC drives; the bad-input cases fail before driving
or within the first seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app
from phevcal.schema import CHANNELS

PLUG = Path(__file__).resolve().parents[1] / "plugins"
EFF = f"{PLUG / 'effects.py'}"
runner = CliRunner()


def _synth(*args):
    return runner.invoke(app, ["synth", *args])


def _error_line(r) -> str:
    """The one error line (progress lines may precede it on stderr)."""
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def wltc_pair(tmp_path_factory):
    """The done-when command, with the run without the plug-in (same seed) in the same batch."""
    d = tmp_path_factory.mktemp("wltc")
    r = _synth("--cycle", "wltc", "--cold-start", "--ambient-temp-c", "23", "--seed", "4", "--json",
               "--effect", f"{EFF}:big_post_start_enrichment", "--out", str(d / "x.parquet"),
               "--baseline-out", str(d / "nominal.parquet"))
    assert r.exit_code == 0, r.output
    s1 = json.loads(r.stdout)
    s0 = dict(s1["baseline"], effects=[], seed=s1["seed"])
    return d, s1, s0


@pytest.mark.slow
def test_done_when_wltc_cold_start_with_plugin(wltc_pair):
    d, s1, s0 = wltc_pair
    df = pd.read_parquet(d / "x.parquet")
    # every canonical channel, 10 Hz, no NaN
    assert list(df.columns) == list(CHANNELS)
    assert np.allclose(np.diff(df["time_s"]), 0.1)
    assert not df.isna().any().any(), df.columns[df.isna().any()].tolist()
    # distance of the driven WLTC class 3b (23.27 km) within driver tolerance
    assert s1["distance_km"] == pytest.approx(23.27, rel=0.02)
    # charge-sustaining: SOC ends near where it started, fuel economy in a physical band
    assert abs(s1["soc_final_frac"] - s1["soc_start_frac"]) < 0.05
    assert 4.0 <= s1["fuel_l_per_100km"] <= 9.0
    assert 4.0 <= s0["fuel_l_per_100km"] <= 9.0
    assert s1["effect_delta"]["fuel_g"] == pytest.approx(s1["fuel_g"] - s0["fuel_g"])
    # coolant starts at ambient and warms toward the thermostat (88-98 degC)
    cool = df["coolant_temp_c"].to_numpy()
    assert cool[:10].mean() == pytest.approx(23.0, abs=1.0)
    assert cool.max() > 75.0 and cool[-100:].mean() > 70.0
    assert cool.max() < 105.0
    # the planted plug-in shows in the difference against the run without it (same seed)
    assert s1["effects"] and not s0["effects"]
    assert s1["fuel_g"] > s0["fuel_g"] + 2.0
    assert s1["seed"] == s0["seed"] == 4


@pytest.mark.slow
def test_planted_effect_is_where_the_plugin_puts_it(wltc_pair):
    d, _, _ = wltc_pair
    a = pd.read_parquet(d / "x.parquet")
    b = pd.read_parquet(d / "nominal.parquet")
    diff = a["fuel_rate_gps"] - b["fuel_rate_gps"]
    on = (a["eng_speed_rpm"] > 500) & (b["eng_speed_rpm"] > 500)
    # shortly after the first engine start the plug-in adds ~0.5 g/s; the off-engine fuel is 0 in both
    first_on = int(np.argmax(on.to_numpy()))
    window = slice(first_on + 10, first_on + 60)
    assert diff.iloc[window].mean() > 0.2
    off = (a["eng_speed_rpm"] < 50) & (b["eng_speed_rpm"] < 50)
    assert abs(diff[off].mean()) < 0.02


@pytest.fixture
def short_cycle(tmp_path):
    cyc = tmp_path / "short.csv"
    t = np.arange(0, 91)
    v = np.clip(np.minimum(t, 90 - t) * 0.8, 0, 16.0)
    pd.DataFrame({"time_s": t, "speed_mps": v}).to_csv(cyc, index=False)
    return cyc


def test_json_summary_fields_and_other_formats(tmp_path, short_cycle):
    r = _synth("--cycle", str(short_cycle), "--seed", "1", "--out", str(tmp_path / "u.mf4"), "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    for k in ("distance_km", "fuel_l", "fuel_l_per_100km", "soc_final_frac", "coolant_start_c",
              "coolant_end_c", "effects", "seed"):
        assert k in s
    assert s["coolant_start_c"] == pytest.approx(90.0, abs=1.0)   # warm start by default
    from asammdf import MDF
    with MDF(tmp_path / "u.mf4") as m:
        assert set(CHANNELS) - {"time_s"} <= set(m.channels_db)


def test_factory_plugin_with_effect_args_and_human_output(tmp_path, short_cycle):
    out, base = tmp_path / "f.csv", tmp_path / "b.csv"
    r = _synth("--cycle", str(short_cycle), "--cold-start", "--soc", "0.28", "--truth", "nominal", "--no-sensors",
               "--effect", f"{EFF}:cold_fuel_factor", "--effect-arg", "threshold_c=80", "--effect-arg", "frac=0.5",
               "--out", str(out), "--baseline-out", str(base))
    assert r.exit_code == 0, r.output
    assert "cold_fuel_factor(threshold_c=80, frac=0.5)" in r.stdout and "difference: fuel +" in r.stdout
    a, b = pd.read_csv(out), pd.read_csv(base)
    on = (a["eng_speed_rpm"] > 500) & (b["eng_speed_rpm"] > 500)
    assert on.sum() > 50
    # +50 % of the fuel while the coolant is below 80 degC (the whole short cold drive)
    ratio = a.loc[on, "fuel_rate_gps"].sum() / b.loc[on, "fuel_rate_gps"].sum()
    assert 1.3 < ratio < 1.6
    r = _synth("--cycle", str(short_cycle), "--effect", f"{EFF}:cold_fuel_factor", "--effect-arg", "nope=1",
               "--out", str(tmp_path / "g.csv"))
    assert r.exit_code != 0 and "rejected its arguments" in _error_line(r) and not (tmp_path / "g.csv").exists()


def test_same_seed_same_log(tmp_path, short_cycle):
    cyc = short_cycle
    outs = []
    for name in ("a.csv", "b.csv", "c.csv"):
        seed = "9" if name != "c.csv" else "10"
        r = _synth("--cycle", str(cyc), "--seed", seed, "--out", str(tmp_path / name))
        assert r.exit_code == 0, r.output
        outs.append(pd.read_csv(tmp_path / name))
    pd.testing.assert_frame_equal(outs[0], outs[1])
    assert not outs[0].equals(outs[2])


@pytest.mark.parametrize("args,match", [
    (["--effect", f"{EFF}:raising_effect"], "raising_effect"),
    (["--effect", f"{PLUG / 'broken_import.py'}:x"], "failed to import"),
    (["--effect", "no_such_pkg_abc.mod:f"], "cannot be imported"),
    (["--vehicle", "/nonexistent/veh.toml"], "veh.toml"),
    (["--truth", "/nonexistent/truth.toml"], "truth.toml"),
])
def test_bad_input_one_line_error_no_output(tmp_path, args, match):
    cyc = tmp_path / "c.csv"
    pd.DataFrame({"time_s": np.arange(30), "speed_mps": np.r_[np.zeros(5), np.full(25, 8.0)]}).to_csv(cyc, index=False)
    out = tmp_path / "o.parquet"
    r = _synth("--cycle", str(cyc), "--out", str(out), *args)
    assert r.exit_code != 0
    err = _error_line(r)
    assert match in err and "fix:" in err, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.csv"]


def test_bad_cycle_file(tmp_path):
    cyc = tmp_path / "bad.csv"
    cyc.write_text("time_s,speed_mps\n0,0\n2,1\n1,2\n")
    r = _synth("--cycle", str(cyc), "--out", str(tmp_path / "o.parquet"))
    assert r.exit_code != 0 and "bad.csv" in _error_line(r)
    assert not (tmp_path / "o.parquet").exists()


def test_bad_parameter_file(tmp_path):
    from phevcal.vehicles import load_vehicle  # noqa: F401  (room present)
    src = Path(__import__("phevcal.vehicles", fromlist=["x"]).__file__).parent / "paper_phev.toml"
    bad = tmp_path / "veh.toml"
    bad.write_text(src.read_text().replace("mass_kg = 1830.0", "mass_kg = -5.0"))
    r = _synth("--cycle", "nedc", "--vehicle", str(bad), "--out", str(tmp_path / "o.parquet"))
    assert r.exit_code != 0 and "mass_kg" in _error_line(r) and str(bad) in _error_line(r)
    assert not (tmp_path / "o.parquet").exists()
