"""Vehicle parameters and ADVISOR-derived maps: golden values computed by hand from the .m files."""

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from phevcal.errors import PhevcalError
from phevcal.vehicles import VehicleParams, list_vehicles, load_vehicle
from phevcal.vehicles.advisor_m import read_advisor_m

VEH_DIR = Path(__file__).resolve().parents[2] / "phevcal" / "vehicles"


def _csv(name):
    import csv
    with open(VEH_DIR / "maps" / "paper_phev" / f"{name}.csv") as f:
        rows = list(csv.DictReader(f))
    return [{k: float(v) for k, v in r.items()} for r in rows]


def test_table1_values():
    v = load_vehicle("paper_phev")
    assert "paper_phev" in list_vehicles()
    assert v.mass_kg == 1830 and v.road.crr == 0.013 and v.road.cd == 0.325 and v.road.frontal_area_m2 == 2.3
    e = v.spec.engine
    assert (e.max_power_kw, e.max_torque_nm, e.max_speed_rpm) == (120, 270, 5200)
    assert (v.spec.mg1.max_power_kw, v.spec.mg1.max_torque_nm, v.spec.mg1.max_speed_rpm) == (50, 115, 9000)
    assert (v.spec.mg2.max_power_kw, v.spec.mg2.max_torque_nm, v.spec.mg2.max_speed_rpm) == (70, 150, 6000)
    b = v.battery
    assert (b.capacity_ah, b.nominal_voltage_v, b.cells_in_series) == (85, 345, 105)


def test_advisor_parser_on_text(tmp_path):
    p = tmp_path / "x.m"
    p.write_text("k=2; % comment\nspd=[1 2 3]*k;  % rpm\nm=0.5*[1 2\n 3 4];\nc=ones(1,3)*(-4);\n")
    d = read_advisor_m(p, ["spd", "m", "c"])
    np.testing.assert_allclose(d["spd"], [2, 4, 6])
    np.testing.assert_allclose(d["m"], [[0.5, 1], [1.5, 2]])
    np.testing.assert_allclose(d["c"], [-4, -4, -4])
    p.write_text("q=[1 2]*foo;\n")
    with pytest.raises(PhevcalError, match="unsupported name"):
        read_advisor_m(p, ["q"])


def test_engine_fuel_map_golden():
    # FC_PRIUS_JPN: fc_fuel_map(1,1) = 0.1513 g/s at 1000 rpm, 6.3 lbft*1.356; scales 5200/4000 and 270/(75.2*1.356)
    spd_s, trq_s = 5200 / 4000, 270 / (75.2 * 1.356)
    rows = _csv("engine_fuel_map")
    r0 = rows[0]
    assert r0["speed_rpm"] == pytest.approx(1000 * spd_s)
    assert r0["torque_nm"] == pytest.approx(6.3 * 1.356 * trq_s, rel=1e-5)
    assert r0["fuel_rate_gps"] == pytest.approx(0.1513 * spd_s * trq_s, rel=1e-5)
    last = rows[-1]  # (4000 rpm, 75.2 lbft) -> 2.7501 g/s
    assert last["speed_rpm"] == pytest.approx(5200) and last["torque_nm"] == pytest.approx(270)
    assert last["fuel_rate_gps"] == pytest.approx(2.7501 * spd_s * trq_s, rel=1e-5)
    v = load_vehicle()
    assert float(v.engine_map.fuel_rate_gps(last["speed_rpm"] - 1e-9, 270 - 1e-9)) == pytest.approx(last["fuel_rate_gps"], rel=1e-4)


def test_engine_wot_capped_at_rated_power():
    v = load_vehicle()
    s = np.linspace(1300, 5200, 50)
    p_kw = v.engine_map.max_torque_nm(s) * s * math.pi / 30 / 1000
    assert p_kw.max() <= 120.01 and p_kw.max() > 119  # linear interpolation of the 1/w cap overshoots < 0.01 kW
    trq_s = 270 / (75.2 * 1.356)
    assert float(v.engine_map.max_torque_nm(1300)) == pytest.approx(57 * 1.356 * trq_s, rel=1e-5)  # CSV keeps 6 digits
    assert float(v.engine_map.max_torque_nm(5200)) == pytest.approx(120e3 / (5200 * math.pi / 30), rel=1e-3)


def test_peak_efficiency_matches_source_nodes():
    # BSFC is preserved by the scaling, so the best node efficiency of the source map is a lower bound
    d = read_advisor_m(VEH_DIR / "advisor" / "FC_PRIUS_JPN.m", ["fc_map_spd", "fc_map_trq", "fc_fuel_map", "fc_max_trq"])
    p_w = np.outer(d["fc_map_spd"], d["fc_map_trq"])
    eff = p_w / (d["fc_fuel_map"] * 42600.0)
    # only nodes inside the source WOT curve and, scaled, within the 120 kW rating count
    inside = (d["fc_map_trq"][None, :] <= d["fc_max_trq"][:, None] + 1e-9) & (p_w * 1.3 * 270 / (75.2 * 1.356) <= 120e3)
    eff = np.where(inside, eff, 0.0)
    v = load_vehicle()
    assert v.engine_map.peak_efficiency >= eff.max() - 1e-9
    assert v.engine_map.peak_efficiency == pytest.approx(eff.max(), abs=0.01)
    assert 0.3 < v.engine_map.peak_efficiency < 0.45


def test_mg2_efficiency_on_envelope_golden():
    # target (3000 rpm, 150 N*m) is 100 % of the envelope -> source at 3000 rpm, 100 % of ITS envelope:
    # mc_max_trq at 3000 rpm = 101.7 + (3000-2820)/(3055-2820)*(93.8-101.7) = 95.65 N*m; eff row 3000 rpm,
    # between 65 (0.96) .. 95 (0.95) .. 125 (0.92) N*m -> 0.95 + (0.65/30)*(0.92-0.95), times 0.95
    t_src = 101.7 + (3000 - 2820) / (3055 - 2820) * (93.8 - 101.7)
    eta = 0.95 * (0.95 + (t_src - 95) / 30 * (0.92 - 0.95))
    row = next(r for r in _csv("mg2_loss_map") if r["speed_rpm"] == 3000 and r["torque_nm"] == 150)
    assert row["efficiency_frac"] == pytest.approx(eta, rel=1e-4)
    assert row["loss_kw"] == pytest.approx((1 / eta - 1) * 150 * 3000 * math.pi / 30 / 1000, rel=1e-4)


def test_battery_golden():
    rows = _csv("battery_ocv_r")
    mid = next(r for r in rows if r["soc_frac"] == 0.5)
    k = 345 / 7.6909
    assert mid["ocv_v"] == pytest.approx(345)
    assert mid["r_dis_ohm"] == pytest.approx(0.0268 * k / (85 / 6), rel=1e-5)
    assert mid["r_chg_ohm"] == pytest.approx(0.0196 * k / (85 / 6), rel=1e-5)
    assert rows[0]["ocv_v"] == pytest.approx(7.2370 * k, rel=1e-5)


def test_machine_envelopes():
    v = load_vehicle()
    for m, t, p in ((v.mot_map, 150, 70), (v.gen_map, 115, 50)):
        s = np.linspace(0, m.max_speed_rpm, 91)
        env = m.max_torque_nm(s)
        assert env[0] == t and np.all(env <= t + 1e-9)
        assert np.max(env * s * math.pi / 30 / 1000) == pytest.approx(p, rel=0.01)


def test_maps_rebuild_byte_identical(tmp_path):
    from phevcal.vehicles.build_maps import build
    shutil.copy(VEH_DIR / "paper_phev.toml", tmp_path / "paper_phev.toml")
    out = build(tmp_path / "paper_phev.toml")
    for f in (VEH_DIR / "maps" / "paper_phev").glob("*.csv"):
        assert (out / f.name).read_bytes() == f.read_bytes(), f.name


def _write_variant(tmp_path, old, new):
    text = (VEH_DIR / "paper_phev.toml").read_text()
    assert old in text
    p = tmp_path / "v.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,field,word", [
    ("mass_kg = 1830.0", "", "vehicle.mass_kg", "missing"),
    ("crr = 0.013", "crr = 0.5", "road.crr", "less than or equal"),
    ("cd = 0.325", "cd = 0.325\ncdd = 1.0", "road.cdd", "unknown"),
    ("thermostat_open_c = 88.0", "thermostat_open_c = 99.0", "engine.thermal", "thermostat_open_c"),
])
def test_validation_errors(tmp_path, old, new, field, word):
    p = _write_variant(tmp_path, old, new)
    with pytest.raises(PhevcalError) as ei:
        load_vehicle(p)
    e = ei.value
    assert e.file == str(p) and e.channel == field and word in str(e) and e.fix
    assert "\n" not in str(e)


def test_roundtrip_and_updates():
    v = load_vehicle()
    d = v.to_dict()
    v2 = VehicleParams.from_dict(d)
    assert v2.engine_map.peak_efficiency == v.engine_map.peak_efficiency
    v3 = v.with_updates({"engine.thermal.mass_kg": 120.0})
    assert v3.spec.engine.thermal.mass_kg == 120.0 and v.spec.engine.thermal.mass_kg == 90.0
    with pytest.raises(PhevcalError):
        v.with_updates({"road.nope": 1.0})
    with pytest.raises(PhevcalError):
        v.with_updates({"road.crr": -1.0})
    with pytest.raises(PhevcalError, match="unknown vehicle"):
        load_vehicle("no_such_car")
