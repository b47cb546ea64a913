"""Ingest building blocks: readers, mapping, validation, resampling, cycle recognition, loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from phevcal.errors import PhevcalError
from phevcal.ingest import ingest, load_dataset
from phevcal.ingest.mapping import apply_mapping, layered, load_mapping
from phevcal.ingest.readers import read_log, split_unit
from phevcal.ingest.recognise import recognise
from phevcal.ingest.resample import resample
from phevcal.ingest.validate import runs, validate

DATA = Path(__file__).resolve().parents[1] / "data"
UDDS_D3 = DATA / "measured" / "d3_2018_camry_udds_61811012.txt"
FIX = DATA / "ingest"


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "artifacts"))
    return tmp_path / "artifacts"


# ------------------------------------------------------------------ readers
def test_split_unit():
    assert split_unit("Dyno_Spd[mph]") == ("Dyno_Spd", "mph")
    assert split_unit("speed (km/h)") == ("speed", "km/h")
    assert split_unit("veh_speed_mps") == ("veh_speed_mps", None)


def test_read_d3():
    raw = read_log(UDDS_D3)
    assert raw.fmt == "d3" and raw.n_rows == 1404
    assert raw.units == {"Time": "s", "Eng_FuelFlow_Direct_DI": "ccps", "Dyno_Spd": "mph"}
    assert raw.columns["Time"][-1] == 1403.0


def test_read_mdf_brings_rates_onto_one_base():
    raw = read_log(FIX / "mdf_three_rates.mf4")
    t = raw.columns["time"]
    assert np.median(np.diff(t)) == pytest.approx(0.01)  # the 100 Hz group is the base
    assert raw.units["VehSpd"] == "km/h" and raw.units["EngN"] == "rpm"
    # the 1 Hz channel (20 + 0.5 t) is linear in t, so interpolation must reproduce it exactly
    assert np.allclose(raw.columns["TCool"], 20 + 0.5 * t)
    assert any("3 rates" in n for n in raw.notes)


def test_truncated_binary_files(tmp_path):
    for src in (FIX / "mdf_three_rates.mf4", FIX / "canonical_udds_10hz.parquet"):
        cut = tmp_path / src.name
        cut.write_bytes(src.read_bytes()[: src.stat().st_size // 3])
        with pytest.raises(PhevcalError, match="not a readable") as e:
            read_log(cut)
        assert str(cut) in str(e.value) and "truncated" in str(e.value)


def test_non_numeric_csv_value(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("time_s,veh_speed_mps\n0,1\n1,abc\n")
    with pytest.raises(PhevcalError, match="cannot read as numbers"):
        read_log(p)


def test_unknown_extension(tmp_path):
    p = tmp_path / "x.xlsx"
    p.write_text("a")
    with pytest.raises(PhevcalError, match="--format"):
        read_log(p)


# ------------------------------------------------------------------ mapping
def test_d3_mapping_converts_units():
    raw = read_log(UDDS_D3)
    m = apply_mapping(raw, load_mapping("d3"), fuel_density_gpl=745.0)
    assert set(m.columns) == {"time_s", "veh_speed_mps", "fuel_rate_gps"}
    i = int(np.argmax(raw.columns["Dyno_Spd"]))
    assert m.columns["veh_speed_mps"][i] == pytest.approx(raw.columns["Dyno_Spd"][i] * 0.44704)
    assert m.columns["fuel_rate_gps"][3] == pytest.approx(1.132e-3 * 745.0)  # 1.132 cm^3/s
    assert m.source_units["fuel_rate_gps"] == "ccps"


def test_mapping_file_errors(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[channels]\nspd = { to = "speed", unit = "mph" }\n')
    with pytest.raises(PhevcalError, match="not a canonical channel"):
        load_mapping(p)
    p.write_text('[channels]\nspd = { to = "veh_speed_mps", unit = "parsec/s" }\n')
    with pytest.raises(PhevcalError, match="unknown unit 'parsec/s'"):
        load_mapping(p)
    p.write_text('colour = "red"\n')
    with pytest.raises(PhevcalError, match="unknown keys"):
        load_mapping(p)
    p.write_text("[channels\n")
    with pytest.raises(PhevcalError, match="not valid TOML"):
        load_mapping(p)


def test_mapped_channel_without_unit_is_an_error(tmp_path):
    csv = tmp_path / "log.csv"
    csv.write_text("t,spd\n0,1\n1,2\n")
    mp = tmp_path / "m.toml"
    mp.write_text('time = "t"\n[channels]\nt = { to = "time_s", unit = "s" }\nspd = "veh_speed_mps"\n')
    with pytest.raises(PhevcalError, match="no unit known for 'spd'"):
        apply_mapping(read_log(csv), layered(load_mapping(mp), "csv"), fuel_density_gpl=745.0)


def test_canonical_passthrough_converts_stated_unit(tmp_path):
    p = tmp_path / "x.parquet"
    sch = pa.schema([pa.field("time_s", pa.float64()),
                     pa.field("veh_speed_mps", pa.float64(), metadata={"unit": "km/h"})])
    pq.write_table(pa.table({"time_s": [0.0, 1.0], "veh_speed_mps": [36.0, 72.0]}, schema=sch), p)
    m = apply_mapping(read_log(p), load_mapping("canonical"), fuel_density_gpl=745.0)
    assert m.columns["veh_speed_mps"].tolist() == pytest.approx([10.0, 20.0])


# ------------------------------------------------------------------ validation
def _cols(n=100, dt=0.1, **extra):
    t = np.arange(n) * dt
    c = {"time_s": t, "veh_speed_mps": 5 + np.sin(t)}
    c.update(extra)
    return c


def test_runs_helper():
    assert runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 2), (4, 4)]
    assert runs(np.zeros(3, bool)) == []


def test_validate_clean_log_has_no_issues():
    out, issues = validate(_cols(), ["time_s", "veh_speed_mps"])
    assert issues == []


def test_validate_duplicate_time():
    c = _cols()
    c["time_s"][40] = c["time_s"][39]
    _, issues = validate(c, ["time_s"])
    assert [(i.severity, i.check) for i in issues] == [("error", "time")]
    assert "duplicated" in issues[0].message and issues[0].rows.startswith("rows 39-40")


def test_validate_gaps():
    c = _cols()
    c["time_s"][50:] += 0.2  # one 0.3 s step: short, interpolated
    _, issues = validate(c, ["time_s"], max_gap_s=5)
    assert [(i.severity, i.check) for i in issues] == [("warning", "gap")]
    c["time_s"][60:] += 10  # a 10 s gap: error
    _, issues = validate(c, ["time_s"], max_gap_s=5)
    assert ("error", "gap") in [(i.severity, i.check) for i in issues]


def test_validate_nan_runs_interpolated_or_rejected():
    f = np.linspace(0.1, 1.0, 100)
    g = f.copy()
    g[10:13] = np.nan
    out, issues = validate(_cols(fuel_rate_gps=g), ["time_s"], max_gap_s=1.0)
    assert [(i.severity, i.check) for i in issues] == [("warning", "nan")]
    assert np.allclose(out["fuel_rate_gps"], f)  # linear data: interpolation restores it
    g = f.copy()
    g[10:40] = np.nan  # 3 s of NaN > 1 s
    _, issues = validate(_cols(fuel_rate_gps=g), ["time_s"], max_gap_s=1.0)
    assert [(i.severity, i.check) for i in issues] == [("error", "nan")] and "rows 10-39" in issues[0].rows


def test_validate_range_spike_clipped_long_run_rejected():
    c = _cols()
    c["veh_speed_mps"][20] = 500.0
    out, issues = validate(c, ["time_s", "veh_speed_mps"])
    assert [(i.severity, i.check) for i in issues] == [("warning", "range")]
    assert out["veh_speed_mps"][20] == 80.0
    c["veh_speed_mps"][30:60] = 500.0
    _, issues = validate(c, ["time_s", "veh_speed_mps"])
    assert ("error", "range") in [(i.severity, i.check) for i in issues]
    assert "mph vs km/h" in [i for i in issues if i.severity == "error"][0].fix


def test_validate_dead_channel_error_only_when_required():
    c = _cols(coolant_temp_c=np.full(100, 90.0))
    _, issues = validate(c, ["time_s", "veh_speed_mps"])
    assert [(i.severity, i.check) for i in issues] == [("warning", "dead")]
    _, issues = validate(c, ["time_s", "veh_speed_mps", "coolant_temp_c"])
    assert [(i.severity, i.check) for i in issues] == [("error", "dead")]


def test_validate_required_missing():
    _, issues = validate(_cols(), ["time_s", "veh_speed_mps", "fuel_rate_gps"])
    assert issues[0].check == "required" and "fuel_rate_gps" in issues[0].message


# ------------------------------------------------------------------ resampling
def test_resample_upsample_linear_and_zoh():
    t = np.arange(0.0, 10.0 + 1e-9, 1.0)
    cols = {"time_s": t + 3.0, "veh_speed_mps": 2 * t, "clutch_s1": (t >= 4.5).astype(float)}
    out, info = resample(cols, 10.0)
    assert out["time_s"][0] == 0 and out["time_s"][-1] == pytest.approx(10.0) and len(out["time_s"]) == 101
    assert np.allclose(out["veh_speed_mps"], 2 * out["time_s"])
    # zero-order hold: 1 from the first source sample with t >= 4.5, i.e. t = 5
    assert out["clutch_s1"][49] == 0 and out["clutch_s1"][50] == 1
    assert info["time_offset_s"] == 3.0 and info["passthrough"] is False


def test_resample_downsample_averages():
    t = np.arange(0, 10, 0.01)
    v = 5 + np.where((np.arange(t.size) % 2) == 0, 1.0, -1.0)  # 50 Hz alternation around 5
    out, info = resample({"time_s": t, "veh_speed_mps": v}, 10.0)
    assert info["anti_alias_box"] is True
    assert np.allclose(out["veh_speed_mps"][1:-1], 5.0, atol=0.1)


def test_resample_passthrough():
    t = np.arange(0, 50) * 0.1
    out, info = resample({"time_s": t, "veh_speed_mps": t.copy()}, 10.0)
    assert info["passthrough"] is True and np.array_equal(out["veh_speed_mps"], t)


# ------------------------------------------------------------------ cycle recognition
def test_recognise_cycles():
    from phevcal.cycles import load_cycle

    h = load_cycle("hwfet")
    v = np.concatenate([h.speed_mps, np.zeros(15), h.speed_mps])
    r = recognise(np.arange(v.size, dtype=float), v)
    assert r["cycle"] == "hwfet" and r["repetitions"] == 2 and r["start_s"] == [0.0, float(h.speed_mps.size + 15)]
    u = load_cycle("udds")
    r = recognise(u.time_s, u.speed_mps)
    assert r["cycle"] == "udds" and r["repetitions"] == 1
    rng = np.random.default_rng(0)
    r = recognise(np.arange(2000.0), np.abs(rng.normal(10, 5, 2000)))
    assert r["cycle"] is None and r["repetitions"] == 0


# ------------------------------------------------------------------ datasets
def test_load_dataset_api_and_refs(home):
    res = ingest([UDDS_D3], "camry")
    for ref in ("camry", "camry@v1", "camry@1", str(res.path)):
        ds = load_dataset(ref)
        assert ds.name == "camry" and ds.version == 1 and ds.hash == res.manifest["hash"]
    assert ds.path == res.path and ds.tests == ["d3_2018_camry_udds_61811012"]
    df = ds.frame(ds.tests[0])
    assert isinstance(df, pd.DataFrame) and list(df.columns) == ["time_s", "veh_speed_mps", "fuel_rate_gps"]
    assert np.allclose(np.diff(df["time_s"]), 0.1)
    schema = pq.read_schema(ds.path / ds.test(ds.tests[0])["file"])
    assert schema.field("fuel_rate_gps").metadata[b"unit"] == b"g/s"
    assert pq.ParquetFile(ds.path / ds.test(ds.tests[0])["file"]).metadata.row_group(0).column(0).compression == "ZSTD"
    with pytest.raises(PhevcalError, match="no test"):
        ds.frame("nope")
    with pytest.raises(PhevcalError, match="has no version"):
        load_dataset("camry@v9")


def test_interrupted_ingest_leaves_nothing(home, monkeypatch):
    import phevcal.ingest.core as core

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(core, "_write_parquet", boom)
    with pytest.raises(KeyboardInterrupt):
        ingest([UDDS_D3], "camry")
    assert not home.exists()


def test_units_added_for_ingest():
    from phevcal import units as U

    assert U.convert([36.0], "km/hr", "m/s")[0] == pytest.approx(10.0)
    assert U.convert([1.0], "rev/s", "rpm")[0] == pytest.approx(60.0)
    assert U.convert([60.0], "ml/min", "g/s", fuel_density_gpl=745.0)[0] == pytest.approx(0.745)
    assert U.convert([1.0], "atm", "kPa")[0] == pytest.approx(101.325)
    assert U.convert([212.0], "°F", "degC")[0] == pytest.approx(100.0)
    with pytest.raises(PhevcalError, match="unknown unit"):
        U.conversion("furlong/fortnight", "m/s")


def test_source_metadata_keeps_cycle_and_split_only(home, tmp_path):
    import json

    t = pq.read_table(FIX / "canonical_udds_10hz.parquet")
    meta = {"cycle": "udds", "split": "validate", "effects": [{"name": "SecretEnrichment", "amplitude_gps": 0.3}]}
    t = t.replace_schema_metadata({b"phevcal_synth": json.dumps(meta).encode()})
    p = tmp_path / "udds_part.parquet"
    pq.write_table(t, p)
    res = ingest([p], "synthlike")
    rec = res.manifest["tests"][0]
    assert rec["declared"] == {"cycle": "udds", "split": "validate"}
    assert rec["source"]["metadata_keys"] == ["phevcal_synth"]
    assert "SecretEnrichment" not in (res.path / "manifest.json").read_text()


def test_csv_with_a_units_row(tmp_path):
    p = tmp_path / "dyno.csv"
    p.write_text("time,speed,coolant\ns,km/h,[degF]\n0,36,212\n1,72,32\n")
    raw = read_log(p)
    assert raw.units == {"time": "s", "speed": "km/h", "coolant": "degF"} and raw.n_rows == 2
    mp = tmp_path / "m.toml"
    mp.write_text('[channels]\nspeed = "veh_speed_mps"\ncoolant = "coolant_temp_c"\n')
    m = apply_mapping(raw, layered(load_mapping(mp), "csv"), fuel_density_gpl=745.0)
    assert m.columns["veh_speed_mps"].tolist() == pytest.approx([10.0, 20.0])
    assert m.columns["coolant_temp_c"].tolist() == pytest.approx([100.0, 0.0])


def test_slow_regular_logger_is_not_a_gap():
    _, issues = validate(_cols(n=50, dt=10.0), ["time_s", "veh_speed_mps"], max_gap_s=5.0)
    assert issues == []


def test_fuel_density_changes_grams_not_litres(home):
    a = ingest([UDDS_D3], "a").manifest["tests"][0]
    b = ingest([UDDS_D3], "b", fuel_density_gpl=835.0).manifest["tests"][0]
    assert b["fuel_g"] == pytest.approx(a["fuel_g"] * 835.0 / 745.0)
    assert b["fuel_l"] == pytest.approx(a["fuel_l"])  # the log measured volume: litres do not depend on it
    with pytest.raises(PhevcalError, match="not a liquid fuel density"):
        ingest([UDDS_D3], "c", fuel_density_gpl=0.745)


def test_csv_with_byte_order_mark(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes("\ufefftime_s,veh_speed_mps\n0,1\n1,2\n".encode("utf-8"))
    raw = read_log(p)
    assert list(raw.columns) == ["time_s", "veh_speed_mps"] and raw.time == "time_s"


def test_mdf_inca_labels_and_backwards_time(tmp_path):
    from asammdf import MDF, Signal

    t = np.arange(0, 20, 0.1)
    m = MDF(version="4.10")
    m.append([Signal(np.full(t.size, 36.0), t, name="VehSpd\\ETKC:1", unit="km/h")])
    m.save(str(tmp_path / "inca.mf4"), overwrite=True)
    m.close()
    mp = tmp_path / "m.toml"
    mp.write_text('[channels]\nVehSpd = "veh_speed_mps"\n')
    mapped = apply_mapping(read_log(tmp_path / "inca.mf4"), layered(load_mapping(mp), "mdf"), fuel_density_gpl=745.0)
    assert mapped.source_names["veh_speed_mps"] == "VehSpd\\ETKC:1"
    assert np.allclose(mapped.columns["veh_speed_mps"], 10.0)
    tb = t.copy()
    tb[100] = tb[98]  # time goes back inside the channel group
    m = MDF(version="4.10")
    m.append([Signal(np.ones(t.size), tb, name="VehSpd", unit="km/h")])
    m.save(str(tmp_path / "back.mf4"), overwrite=True)
    m.close()
    with pytest.raises(PhevcalError, match="time goes backwards") as e:
        read_log(tmp_path / "back.mf4")
    assert e.value.channel == "VehSpd" and "rows 99-100" in str(e.value)


def test_mapping_scale_flips_sign(tmp_path):
    csv = tmp_path / "log.csv"
    csv.write_text("time_s,ibat[A],spd[km/h]\n0,10,36\n1,-5,36\n")
    mp = tmp_path / "m.toml"
    mp.write_text('[channels]\nibat = { to = "bat_current_a", scale = -1 }\nspd = "veh_speed_mps"\n')
    m = apply_mapping(read_log(csv), layered(load_mapping(mp), "csv"), fuel_density_gpl=745.0)
    assert m.columns["bat_current_a"].tolist() == [-10.0, 5.0]
    mp.write_text('[channels]\nibat = { to = "bat_current_a", scale = 0 }\n')
    with pytest.raises(PhevcalError, match="non-zero"):
        load_mapping(mp)
