"""calibrate, select-features, fit-residual and plant list/show end to end through the CLI.

The dataset is made here: logs whose engine operating point follows a drive cycle, with
"measured" channels from the physics replay of a *truth* vehicle that differs from the nominal one
(thermal mass, a fuel-map spread, a post-start enrichment, a coolant sensor lag) -- so there is a
real, learnable residual. Short tests keep this fast.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

torch = pytest.importorskip("torch")
torch.set_num_threads(1)
runner = CliRunner()
CHANNELS_OUT = ["throttle_deg", "egr_valve_frac", "intake_press_kpa", "exhaust_press_kpa", "intake_temp_c",
                "exhaust_temp_c", "egr_temp_c", "throttle_air_gps", "egr_flow_gps", "cyl_air_gps", "vol_eff_frac",
                "oil_temp_c", "lambda_ratio"]


def _log(cycle: str, seed: int, n_s: int, cold: bool, heated: bool = False):
    """``heated``: the truth's coolant is heated by all the fuel it burns, the fuel the nominal
    model lacks (the +4 % and the post-start enrichment) included."""
    from phevcal.cycles import load_cycle
    from phevcal.residual.replay import replay
    from phevcal.vehicles import load_vehicle

    rng = np.random.default_rng(seed)
    truth = load_vehicle("paper_phev").with_updates({"engine.thermal.mass_kg": 120.0, "engine.mvm.mu": 0.4})
    v = load_cycle(cycle).speed_mps[:n_s]
    a = np.gradient(v)
    p_dem = np.maximum((1830 * a + 240 + 0.45 * v * v) * v / 1000.0, 0.0)
    on = (p_dem > 6.0) | (np.convolve(p_dem > 6.0, np.ones(8), "same") > 0)
    w = np.where(on, np.minimum(1300 + 300 * np.sqrt(p_dem + 1), 4500), 0.0)
    tq = np.where(on, np.clip(p_dem * 1000 / (w * np.pi / 30 + 1e-9) + 20, 5, 250), 0.0)
    amb = 25.0
    t0 = amb if cold else 88.0
    f1 = pd.DataFrame({"time_s": np.arange(n_s, dtype=float), "eng_speed_rpm": w, "eng_torque_nm": tq,
                       "ambient_temp_c": amb, "veh_speed_mps": v})
    st0 = {"coolant_temp_c": t0, "oil_temp_c": t0, "ambient_temp_c": amb}
    r = replay(truth, f1, start=st0)
    starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    since = np.full(n_s, 1e9)
    for s in starts:
        since[s:] = np.arange(n_s - s)
    burnt = np.where(on, r["fuel_a_gps"] * 1.04 + 0.35 * np.exp(-since / 15.0), 0.0)
    if heated:
        r = replay(truth, f1, start=st0, heat_fuel_total=burnt)
    fuel = burnt + rng.normal(0, 0.01, n_s) * on
    cool = r["coolant_dynamic_c"].to_numpy().copy()
    lag = np.empty_like(cool)
    lag[0] = t0
    for k in range(1, n_s):
        lag[k] = lag[k - 1] + (cool[k] - lag[k - 1]) / 12.0
    df = {"time_s": f1["time_s"], "veh_speed_mps": v, "ambient_temp_c": amb, "eng_speed_rpm": w,
          "eng_torque_nm": tq, "coolant_temp_c": lag + rng.normal(0, 0.05, n_s), "fuel_rate_gps": fuel}
    for c in CHANNELS_OUT:
        df[c] = r[c].to_numpy()
    d1 = pd.DataFrame(df)
    t10 = np.arange(0, n_s - 1 + 1e-9, 0.1)
    return pd.DataFrame({c: np.interp(t10, d1["time_s"], d1[c]) for c in d1.columns})


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    root = tmp_path_factory.mktemp("res")
    old = {k: os.environ.get(k) for k in ("PHEVCAL_HOME", "PHEVCAL_DB")}
    os.environ["PHEVCAL_HOME"] = str(root / "artifacts")
    os.environ.pop("PHEVCAL_DB", None)
    files = []
    for tid, cyc, seed, n, cold in [("nedc_cold", "nedc", 1, 360, True), ("nedc_warm", "nedc", 2, 300, False),
                                    ("udds_cold", "udds", 3, 300, True), ("wltc_cold", "wltc", 4, 360, True)]:
        p = root / f"{tid}.parquet"
        _log(cyc, seed, n, cold).to_parquet(p)
        files.append(p)
    r = runner.invoke(app, ["ingest", *map(str, files), "--name", "toy", "--json"])
    assert r.exit_code == 0, r.output
    yield root
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _json(*args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def _split():
    return "train=nedc;validation=udds;test=wltc"


def test_calibrate_select_fit_show(home):
    cal = _json("calibrate", "--dataset", "toy", "--split", _split(), "--json")
    groups = {g["group"]: g for g in cal["groups"]}
    assert "thermal" in groups and "fuel_coolant" in groups
    th = groups["thermal"]
    assert th["error_after"]["train"]["rmse"] < th["error_before"]["train"]["rmse"]
    assert th["parameters"]["engine.thermal.mass_kg"]["std_err"] > 0
    assert any(s["group"] == "road" for s in cal["skipped"])  # no machine channels in these logs
    assert cal["plant"]["name"] == "toy-calibrated"

    sel = _json("select-features", "--dataset", "toy", "--target", "coolant", "--split", _split(), "--json")
    assert sel["selected"] and set(sel["selected"]) <= {r["channel"] for r in sel["table"]}
    assert sel["importance_type"] == "gain" and "paper" in sel and len(sel["figures"]) == 4

    fit = _json("fit-residual", "--dataset", "toy", "--model", "all", "--target", "both", "--split", _split(),
                "--max-epochs", "4", "--svr-max-samples", "200", "-M", "4", "--history", "off", "--json")
    recs = fit["comparison"]
    assert {r["model"] for r in recs} == {"dynamic", "quasi_static", "average", "svm", "mlp", "rnn", "lstm"}
    for r in recs:
        assert set(r) == {"target", "model", "mode", "split", "mae", "mse", "mre", "unit"}
    assert fit["plant"]["name"] == "hybrid" and fit["plant"]["version"] == "v1"
    assert fit["info"]["coolant"]["svm"]["n_train_samples"] == 200
    assert len(fit["figures"]) == 5

    def mae(t, m):
        return next(r["mae"] for r in recs if (r["target"], r["model"], r["mode"], r["split"]) ==
                    (t, m, "free_run", "test"))
    # the learned correction helps on the held-out cycle (free-running), for both targets
    assert mae("coolant", fit["chosen"]["coolant"]) < mae("coolant", "dynamic")
    assert mae("fuel", fit["chosen"]["fuel"]) < mae("fuel", "average")

    # the written plant loads (hashes checked) and steps with the real PhysicsPlant, batched
    from phevcal.plant import load_plant
    hp = load_plant("hybrid", batch=4)
    assert hp.ref == "hybrid@v1"
    hp.reset(soc_frac=np.full(4, 0.34), coolant_temp_c=np.full(4, 25.0), ambient_temp_c=np.full(4, 25.0))
    for k in range(5):
        o = hp.step(np.full(4, 8.0 + k), np.full(4, 0.8), np.full(4, -5.0))
    assert np.all(np.isfinite(o["coolant_temp_c"])) and np.all(o["fuel_rate_gps"] >= 0)
    assert not np.allclose(o["coolant_temp_c"], o["coolant_temp_dynamic_c"])

    # a select-features report can be the feature list (lineage names the report)
    fit2 = _json("fit-residual", "--dataset", "toy", "--model", "mlp", "--target", "coolant", "--split", _split(),
                 "--max-epochs", "2", "-M", "2", "--history", "off", "--name", "hybrid-rep",
                 "--features", f"coolant=@{sel['report_dir']}", "--json")
    assert fit2["features"]["coolant"] == sel["selected"]
    rep = _json("plant", "show", "hybrid-rep", "--json")
    assert rep["lineage"]["feature_selection"]["reports"]["coolant"].endswith("selection.json")

    show = _json("plant", "show", "hybrid", "--json")
    assert show["lineage"]["dataset_hash"] and show["lineage"]["fit_run"] == fit["run_id"]
    assert show["lineage"]["base_plant"] == "toy-calibrated@v1"
    assert set(show["residuals"]) == {"coolant", "fuel"}
    r = runner.invoke(app, ["plant", "list"])
    assert r.exit_code == 0 and "hybrid@v1" in r.output and "toy-calibrated@v1" in r.output
    r = runner.invoke(app, ["plant", "show", "hybrid"])
    assert r.exit_code == 0 and "residual fuel" in r.output
    lst = _json("plant", "list", "--json")
    assert {(p["name"], p["version"]) for p in lst["plants"]} >= {("hybrid", "v1"), ("toy-calibrated", "v1")}
    runs = _json("runs", "list", "--json")
    stages = {r["stage"] for r in (runs["runs"] if isinstance(runs, dict) else runs)}
    assert {"calibrate", "select-features", "fit-residual"} <= stages


def test_fit_residual_bad_input_writes_nothing(home):
    plants = Path(os.environ["PHEVCAL_HOME"]) / "plants"
    before = sorted(p.as_posix() for p in plants.rglob("*")) if plants.exists() else []
    for args, msg in [(["--model", "gru"], "unknown model 'gru'"),
                      (["--split", "train=nedc;test=wltc"], "validation split has no tests"),
                      (["--features", "coolant=no_such_channel"], "no_such_channel"),
                      (["--target", "oil"], "unknown target"),
                      (["--coolant-heat", "exhaust"], "unknown --coolant-heat"),
                      (["--coolant-heat", "corrected"], "needs both residual models")]:
        r = runner.invoke(app, ["fit-residual", "--dataset", "toy", "--target", "coolant", "--max-epochs", "1",
                                *args] if "--target" not in args else
                          ["fit-residual", "--dataset", "toy", *args])
        assert r.exit_code != 0 and msg in r.output, (args, r.output)
    after = sorted(p.as_posix() for p in plants.rglob("*")) if plants.exists() else []
    assert after == before


def test_tampered_plant_show_is_refused(home):
    r = runner.invoke(app, ["plant", "create", "--name", "physics", "--json"])
    assert r.exit_code == 0, r.output
    path = Path(json.loads(r.stdout)["path"]) / "physics" / "plant.json"
    os.chmod(path, 0o644)
    path.write_text('{"dt_s": 0.5}')
    r = runner.invoke(app, ["plant", "show", "physics"])
    assert r.exit_code != 0 and "hash mismatch" in r.output


def test_calibrate_on_logs_without_engine_channels_is_clear(home):
    d3 = sorted((Path(__file__).resolve().parents[1] / "data" / "measured").glob("d3_2018_camry_*.txt"))
    r = runner.invoke(app, ["ingest", *map(str, d3), "--name", "camry", "--json"])
    assert r.exit_code == 0, r.output
    plants = Path(os.environ["PHEVCAL_HOME"]) / "plants"
    before = sorted(p.name for p in plants.iterdir()) if plants.exists() else []
    r = runner.invoke(app, ["calibrate", "--dataset", "camry", "--split", "train=udds;validation=hwfet;test=us06"])
    assert r.exit_code == 2 and "no parameter group is identifiable" in r.output
    assert (sorted(p.name for p in plants.iterdir()) if plants.exists() else []) == before


def test_calibrate_from_a_plant_keeps_its_effects_and_fits_the_lag_jointly(home):
    """calibrate --plant: starts from a plant's physics and declared effects (what diagnose writes),
    --groups thermal fits the thermal group only, --sensor joint puts the sensor lag inside it, and
    the plant written keeps the effects with lineage to the base plant; a bad --sensor writes nothing."""
    from phevcal.physics.declared import DeclaredEffect, Term
    from phevcal.plant import save_plant
    from phevcal.plant.artifact import read_plant
    from phevcal.vehicles import load_vehicle

    eff = DeclaredEffect("post_start", "fuel_rate_gps",
                         terms=[Term("t_since_engine_start_s", "exp_decay", {"tau_s": 15.0}, coef=0.35)])
    base = save_plant("with-eff", load_vehicle("paper_phev"), effects=[eff])
    cal = _json("calibrate", "--dataset", "toy", "--split", _split(), "--plant", f"with-eff@{base['version']}",
                "--groups", "thermal", "--sensor", "joint", "--thermal-params", "+thermostat_open_c",
                "--name", "cal-eff", "--json")
    assert [g["group"] for g in cal["groups"]] == ["thermal"]
    fitted = set(cal["groups"][0]["parameters"])
    assert {"engine.thermal.coolant_sensor_tau_s", "engine.thermal.thermostat_open_c",
            "engine.thermal.mass_kg"} <= fitted
    assert cal["base_plant"] == f"with-eff@{base['version']}" and cal["effects"] == ["post_start"]
    info = read_plant(f"cal-eff@{cal['plant']['version']}")
    assert [e["name"] for e in info["effects"]] == ["post_start"]
    assert info["lineage"]["base_plant"] == f"with-eff@{base['version']}"
    tau = info["vehicle"]["spec"]["engine"]["thermal"]["coolant_sensor_tau_s"]
    assert tau == pytest.approx(cal["parameters"]["engine.thermal.coolant_sensor_tau_s"]["value"]) and tau > 0
    plants = Path(os.environ["PHEVCAL_HOME"]) / "plants" / "cal-eff"
    before = sorted(p.name for p in plants.iterdir())
    r = runner.invoke(app, ["calibrate", "--dataset", "toy", "--split", _split(), "--plant", "with-eff",
                            "--sensor", "sideways", "--name", "cal-eff"])
    assert r.exit_code == 2 and "--sensor" in r.output
    assert sorted(p.name for p in plants.iterdir()) == before


def test_calibrate_groups_are_named_and_checked(home):
    """--groups takes every group calibrate reports (thermal and coolant_sensor included); an unknown
    one is refused before anything is fitted, naming the valid ones; coolant_sensor alone fits the lag."""
    plants = Path(os.environ["PHEVCAL_HOME"]) / "plants"
    before = sorted(p.name for p in plants.iterdir()) if plants.exists() else []
    r = runner.invoke(app, ["calibrate", "--dataset", "toy", "--split", _split(), "--groups", "thermal,bogus"])
    assert r.exit_code != 0 and "bogus" in r.output and "coolant_sensor" in r.output and "thermal" in r.output
    assert (sorted(p.name for p in plants.iterdir()) if plants.exists() else []) == before
    cal = _json("calibrate", "--dataset", "toy", "--split", _split(), "--groups", "coolant_sensor",
                "--name", "lag-only", "--json")
    assert [g["group"] for g in cal["groups"]] == ["coolant_sensor"]


def test_coolant_heated_by_the_corrected_fuel(home):
    """Logs whose coolant is heated by fuel the model does not burn: --coolant-heat auto finds, on
    validation, that the corrected fuel should heat the coolant, writes a coupled plant, and the
    coupled plant's held-out coolant error is below the plant heated by the physics' own fuel."""
    root = Path(home)
    files = []
    for tid, cyc, seed, n, cold in [("nedc_cold", "nedc", 11, 400, True), ("nedc_cold2", "nedc", 12, 400, True),
                                    ("udds_cold", "udds", 13, 360, True), ("wltc_cold", "wltc", 14, 400, True)]:
        p = root / f"heat_{tid}.parquet"
        _log(cyc, seed, n, cold, heated=True).to_parquet(p)
        files.append(p)
    _json("ingest", *map(str, files), "--name", "toyheat", "--json")
    common = ["fit-residual", "--dataset", "toyheat", "--model", "mlp", "--target", "both", "--split", _split(),
              "--max-epochs", "20", "-M", "4", "--history", "off", "--guard", "off", "--json"]
    auto = _json(*common, "--name", "heat-auto", "--coolant-heat", "auto")
    plain = _json(*common, "--name", "heat-plain", "--coolant-heat", "physics")
    ch = auto["coolant_heat"]
    assert ch["mode"] == "auto" and ch["used"] == "corrected"
    assert ch["validation_coolant_mae"]["corrected"] < ch["validation_coolant_mae"]["physics"]
    assert plain["coolant_heat"] == {"mode": "physics", "used": "physics"}

    def mae(fit, t, m, split="test"):
        return next(r["mae"] for r in fit["comparison"] if (r["target"], r["model"], r["mode"], r["split"]) ==
                    (t, m, "free_run", split))
    # the physics baseline is the same in both (the physics as it stands); the coupled plant is better
    assert mae(auto, "coolant", "dynamic") == pytest.approx(mae(plain, "coolant", "dynamic"))
    assert mae(auto, "coolant", "mlp") < mae(plain, "coolant", "mlp")
    # the plant says how it heats its coolant, and the thermal re-fit is in its calibration record
    from phevcal.plant import load_plant, read_plant
    info = read_plant("heat-auto")
    assert info["plant"]["coolant_heat"] == "corrected_fuel"
    assert "coolant_heat_refit" in info["calibration"]
    assert read_plant("heat-plain")["plant"]["coolant_heat"] == "physics"
    assert _json("plant", "show", "heat-auto", "--json")["coolant_heat"] == "corrected_fuel"
    hp = load_plant("heat-auto")
    assert hp.coolant_heat == "corrected_fuel"
    hp.reset(soc_frac=0.3, coolant_temp_c=25.0, ambient_temp_c=25.0)
    for _ in range(5):
        o = hp.step(12.0, 0.0, -10.0)
    assert np.isfinite(o["coolant_temp_c"])

    # diagnose on it: the coolant is heated by the parent's corrected fuel there too, the hybrid
    # before/after is run coupled, and a new version stays a coupled plant
    d = _json("diagnose", "--plant", "heat-auto", "--dataset", "toyheat", "--target", "fuel", "--max-effects", "1",
              "--split", _split(), "--json")
    assert d["coolant_heat"] == "corrected_fuel"
    assert d["effects"], "the post-start enrichment of these logs is traced"
    child = read_plant(f"{d['plant']['name']}@{d['plant']['version']}")
    assert child["plant"]["coolant_heat"] == "corrected_fuel"
    assert child["lineage"]["parent_plant"] == "heat-auto@v1"
    assert d["hybrid"]["status"] == "refit"

