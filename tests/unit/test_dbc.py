"""The DBC: shipped file matches the signal table, round trips within the quantisation, bad DBCs fail clearly."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.errors import PhevcalError
from phevcal.sil import dbc


def test_shipped_dbc_is_the_signal_table(tmp_path):
    out = dbc.write_dbc(tmp_path / "gen.dbc")
    assert out.read_text() == dbc.DEFAULT_DBC.read_text(), "regenerate phevcal/sil/phevcal.dbc with dbc.write_dbc"


def test_state_round_trip_within_half_a_quantum():
    db = dbc.load_dbc()
    codec = dbc.Codec(db)
    q = dbc.quantisation(db)
    rng = np.random.default_rng(0)
    for _ in range(50):
        st = dict(speed_mps=rng.uniform(0, 40), accel_mps2=rng.uniform(-3, 3),
                  demand_power_kw=rng.uniform(-80, 120), eng_power_kw=rng.uniform(0, 100),
                  soc_frac=rng.uniform(0.2, 0.9), coolant_temp_c=rng.uniform(-10, 110),
                  remaining_distance_m=rng.uniform(0, 30000), eng_on=bool(rng.integers(2)), mode=int(rng.integers(4)))
        prev = rng.uniform(0, 36, size=int(rng.integers(0, dbc.PREVIEW_MAX + 1)))
        obs = dbc.quantise_state(codec, 7, 7.0, st, prev)
        for k in ("speed_mps", "accel_mps2", "demand_power_kw", "eng_power_kw", "soc_frac", "coolant_temp_c",
                  "remaining_distance_m"):
            assert abs(obs[k] - st[k]) <= q[k] / 2 + 1e-12, k
        assert obs["eng_on"] == st["eng_on"] and obs["mode"] == st["mode"] and obs["step"] == 7
        assert len(obs["preview_speed_mps"]) == len(prev)
        if len(prev):
            assert np.max(np.abs(obs["preview_speed_mps"] - prev)) <= q["preview_speed_mps"] / 2 + 1e-12
    assert codec.saturated == {}


def test_out_of_range_values_saturate_and_are_counted():
    codec = dbc.Codec(dbc.load_dbc())
    st = dict(speed_mps=10, accel_mps2=0, demand_power_kw=400.0, eng_power_kw=0, soc_frac=0.5,
              coolant_temp_c=90, remaining_distance_m=1000)
    obs = dbc.quantise_state(codec, 0, 0.0, st)
    assert obs["demand_power_kw"] == pytest.approx(327.67)
    assert codec.saturated == {"DemPwr": 1}


def test_command_round_trip_and_checksum():
    codec = dbc.Codec(dbc.load_dbc())
    for kind, val in ((dbc.CMD_EF, 1.23456), (dbc.CMD_ENG_PWR, 42.123), (dbc.CMD_BAT_PWR, -17.456)):
        f = codec.encode_command(dbc.Command(kind, val, mode_req=2, step=70000, alive=17))[0]
        c = codec.decode_command(f)
        assert c.kind == kind and c.mode_req == 2 and c.step == 70000 % 65536 and c.alive == 1
        assert abs(c.value - val) <= (1e-4 if kind == dbc.CMD_EF else 0.01) / 2 + 1e-12
        bad = bytearray(f.data)
        bad[1] ^= 0x01
        f.data = bad
        assert codec.decode_command(f) is None  # checksum catches a flipped bit
    c = codec.decode_command(codec.encode_command(dbc.Command(dbc.CMD_EF, 1.0, mode_req=None))[0])
    assert c.mode_req is None


def _without_line(tmp_path, needle):
    text = dbc.DEFAULT_DBC.read_text().splitlines()
    kept = [ln for ln in text if needle not in ln]
    assert len(kept) < len(text)
    p = tmp_path / "user.dbc"
    p.write_text("\n".join(kept) + "\n")
    return p


def test_dbc_lacking_a_required_signal_names_it(tmp_path):
    p = _without_line(tmp_path, "SG_ SOC :")
    with pytest.raises(PhevcalError) as e:
        dbc.load_dbc(p)
    msg = str(e.value)
    assert "SOC" in msg and "PHEV_VehState2" in msg and str(p) in msg and "fix:" in msg


def test_dbc_with_wrong_unit_fails(tmp_path):
    p = tmp_path / "unit.dbc"
    p.write_text(dbc.DEFAULT_DBC.read_text().replace(' SG_ VehSpd : 0|16@1+ (0.001,0) [0|65.535] "m/s"',
                                                     ' SG_ VehSpd : 0|16@1+ (0.001,0) [0|65.535] "km/h"'))
    assert p.read_text() != dbc.DEFAULT_DBC.read_text()
    with pytest.raises(PhevcalError, match="VehSpd.*km/h"):
        dbc.load_dbc(p)


def test_unreadable_dbc(tmp_path):
    p = tmp_path / "junk.dbc"
    p.write_text("BO_ this is not a dbc\n")
    with pytest.raises(PhevcalError, match="cannot parse DBC"):
        dbc.load_dbc(p)
    with pytest.raises(PhevcalError, match="not found"):
        dbc.load_dbc(tmp_path / "missing.dbc")
