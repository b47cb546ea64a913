"""`phevcal diagnose` end to end on virtual-dyno logs with effects planted through synth's
plug-ins (tests/plugins_diag/effects.py), which the diagnosis cannot read: it sees only the
ingested dataset and the nominal plant artifact.

Truth vehicle = the nominal model ("nominal" truth) + white sensor noise
(tests/plugins_diag/noise_only_sensors.toml) + the planted effects, so the control (no plug-in)
differs from the model by noise alone. Planted values lie between the library's grid points
(time constants 15/40 s around 27 s; knots spread over each channel's range). A third set with warmer
starts carries a thermostat-like cooling above 83 °C for the coolant target; a fourth, at four
test-cell temperatures, a +10 % fuel change while the intake air is above 29 °C.
Short cycle pieces at a 1 s step keep it fast.
"""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

PLUG = Path(__file__).resolve().parents[1] / "plugins_diag"
SENSORS = PLUG / "noise_only_sensors.toml"
AMP, TAU = 0.28, 27.0            # PostStartEnrichment defaults
LOAD = 0.47                      # AccessoryLoad default
FRAC, P_KW = 0.12, 27.0          # PowerEnrichment defaults
PIECES = [("udds", 0, 520, 25.0), ("wltc", 0, 520, 30.0), ("hwfet", 0, 520, 60.0), ("wltc", 900, 1420, 25.0)]
# warmer starts for the thermostat (it acts above 83 degC)
WARM = [("udds", 0, 700, 40.0), ("wltc", 0, 700, 60.0), ("hwfet", 0, 700, 70.0), ("wltc", 900, 1600, 50.0)]
K_KW, KNOT_C = -0.9, 83.0       # Thermostat defaults
# different test-cell temperatures, so that the intake temperature is not a function of the coolant's
AMBIENT = [("udds", 0, 520, 25.0, 25.0), ("wltc", 0, 520, 30.0, 30.0), ("hwfet", 0, 520, 22.0, 22.0),
           ("wltc", 900, 1420, 28.0, 28.0)]
HOT_FRAC, HOT_C = 0.10, 29.0     # HotIntakeEnrichment defaults


def _logs(root: Path, effects, tag, pieces=PIECES):
    from phevcal.cycles import Cycle, load_cycle
    from phevcal.synth.drive import drive, write
    files = []
    for i, (cy, a, b, tc, *amb) in enumerate(pieces):
        c = load_cycle(cy)
        piece = Cycle(name=f"{cy}_{i}", time_s=c.time_s[a:b] - c.time_s[a], speed_mps=c.speed_mps[a:b])
        r = drive(piece, effects=effects, seed=i, truth="nominal", sensors=str(SENSORS), coolant_temp_c=tc,
                  ambient_temp_c=amb[0] if amb else 25.0, dt_s=1.0)
        files.append(write(r, root / f"{tag}_{i}.parquet"))
    return files


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("diag")
    mp.setenv("PHEVCAL_HOME", str(root / "artifacts"))
    mp.setenv("PHEVCAL_DB", str(root / "artifacts" / "phevcal.db"))
    from phevcal.plant.artifact import save_plant
    from phevcal.vehicles import load_vehicle
    save_plant("nominal", load_vehicle("paper_phev"))
    runner = CliRunner()
    planted = [f"{PLUG / 'effects.py'}:{n}" for n in ("PostStartEnrichment", "AccessoryLoad", "PowerEnrichment")]
    for tag, effs, pieces in (("planted", planted, PIECES), ("control", [], PIECES),
                              ("warm", [f"{PLUG / 'effects.py'}:Thermostat"], WARM),
                              ("hot", [f"{PLUG / 'effects.py'}:HotIntakeEnrichment"], AMBIENT)):
        files = _logs(root, effs, tag, pieces)
        r = runner.invoke(app, ["ingest", *map(str, files), "--name", tag, "--rate-hz", "1", "--json"])
        assert r.exit_code == 0, r.output
    yield root
    mp.undo()


def _diagnose(dataset):
    r = CliRunner().invoke(app, ["diagnose", "--plant", "nominal@v1", "--dataset", dataset, "--target", "fuel",
                                 "--target", "electrical", "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def planted(home):
    return _diagnose("planted")


def _heldout(out, target, stage, model="physics"):
    return [e for e in out["errors"] if e["target"] == target and e["split"] == "held_out" and e["stage"] == stage
            and e["model"] == model][0]


def _terms(out, target):
    return [t for e in out["effects"] if e["target"] == target for t in e["terms"]]


def _said(out):
    return "\n".join(e["statement"][:220] for e in out["effects"])


def test_post_start_enrichment(planted):
    ps = [t for t in _terms(planted, "fuel") if t["form"] == "exp_decay" and t["signal"] == "t_since_engine_start_s"]
    assert ps, _said(planted)
    main = max(ps, key=lambda t: abs(t["coef"]))      # a second, small start transient may come too
    assert main["coef"] == pytest.approx(AMP, rel=0.25), _said(planted)
    assert main["params"]["tau_s"] == pytest.approx(TAU, rel=0.25), _said(planted)
    assert main["ci_low"] < main["coef"] < main["ci_high"]


def test_power_enrichment_is_multiplicative(planted):
    """+12 % of the fuel above 27 kW: found as a percentage (fuel_rate_gps × step), not as a fixed
    g/s step -- the library offers both parametrisations and held-out evidence picks one."""
    mult = [t for t in _terms(planted, "fuel") if t["form"] == "product"
            and {f["signal"] for f in t["params"]["factors"]} == {"fuel_rate_gps", "eng_power_kw"}]
    assert len(mult) == 1, _said(planted)
    facs = {f["signal"]: f for f in mult[0]["params"]["factors"]}
    assert facs["fuel_rate_gps"]["form"] == "linear" and facs["eng_power_kw"]["form"] == "step_above"
    assert facs["eng_power_kw"]["params"]["threshold"] == pytest.approx(P_KW, rel=0.25)
    assert mult[0]["coef"] == pytest.approx(FRAC, rel=0.25)
    assert mult[0]["ci_low"] < mult[0]["coef"] < mult[0]["ci_high"]
    # and the absolute step it used to be taken for is not there as well
    assert not [t for t in _terms(planted, "fuel") if t["form"] == "step_above" and t["signal"] == "eng_power_kw"]


def test_engine_start_clock_and_power_threshold_are_the_fuel_drivers(planted):
    fuel = _terms(planted, "fuel")
    sigs = json.dumps([t["signal"] for t in fuel] + [t["params"] for t in fuel])
    assert "t_since_engine_start_s" in sigs and "eng_power_kw" in sigs, _said(planted)
    # the time constant of the start clock is found whatever the term's form
    taus = [f["params"]["tau_s"] for t in fuel for f in ([t] if t["form"] != "product" else t["params"]["factors"])
            if f["form"] == "exp_decay" and f["signal"] == "t_since_engine_start_s"]
    assert any(tau == pytest.approx(TAU, rel=0.25) for tau in taus), _said(planted)
    thr = [f["params"].get("threshold") for t in fuel for f in ([t] if t["form"] != "product" else t["params"]["factors"])
           if f["form"] == "step_above" and f["signal"] == "eng_power_kw"]
    assert any(x == pytest.approx(P_KW, rel=0.25) for x in thr), _said(planted)


def test_accessory_load(planted):
    el = _terms(planted, "electrical")
    const = [t for t in el if t["form"] == "constant"]
    assert len(const) == 1, _said(planted)
    assert const[0]["coef"] == pytest.approx(LOAD, rel=0.25)
    assert const[0]["ci_low"] < const[0]["coef"] < const[0]["ci_high"]


def test_heldout_error_halves_and_plant_version_written(planted):
    out = planted
    for tgt in ("fuel", "electrical"):
        b, a = _heldout(out, tgt, "before"), _heldout(out, tgt, "after")
        assert a["mae"] < 0.5 * b["mae"], (tgt, b, a)
        assert {"target", "test", "stage", "model", "mae", "mse", "mre", "unit"} <= set(a)
    assert out["figures"] and all(Path(f).is_file() for f in out["figures"])
    assert 0 < out["residual_after"]["fuel"]["energy_left_share"] < 0.5
    from phevcal.physics.declared import effects_from_list
    from phevcal.plant.artifact import read_plant
    from phevcal.tracking import Store
    info = read_plant(f"nominal@{out['plant']['version']}")
    assert {e.target for e in effects_from_list(info["effects"])} == {"fuel_rate_gps", "elec_load_kw"}
    assert info["lineage"]["diagnosis_run"] == out["run_id"] and info["lineage"]["parent_plant"] == "nominal@v1"
    st = Store()
    assert st.get_run(out["run_id"])["status"] == "finished"
    st.close()


def test_thermostat_on_the_coolant_heat_flow(home):
    r = CliRunner().invoke(app, ["diagnose", "--plant", "nominal@v1", "--dataset", "warm", "--target", "coolant",
                                 "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    terms = _terms(out, "coolant")
    hinge = [t for t in terms if t["signal"] == "coolant_temp_c" and t["form"] == "hinge_above"]
    assert len(hinge) == 1, _said(out)
    assert hinge[0]["params"]["knot"] == pytest.approx(KNOT_C, rel=0.25)
    assert hinge[0]["coef"] == pytest.approx(K_KW, rel=0.25)
    b, a = _heldout(out, "coolant", "before"), _heldout(out, "coolant", "after")
    assert a["mae"] < 0.5 * b["mae"] and a["unit"] == "°C", (b, a)


def test_multiplicative_fuel_change_with_intake_temperature(home):
    out = _diagnose("hot")
    mult = [t for t in _terms(out, "fuel") if t["form"] == "product"]
    assert len(mult) == 1, _said(out)
    facs = {f["signal"]: f for f in mult[0]["params"]["factors"]}
    assert set(facs) == {"fuel_rate_gps", "intake_temp_c"}, _said(out)
    assert facs["fuel_rate_gps"]["form"] == "linear" and facs["intake_temp_c"]["form"] == "step_above"
    assert facs["intake_temp_c"]["params"]["threshold"] == pytest.approx(HOT_C, rel=0.25)
    assert mult[0]["coef"] == pytest.approx(HOT_FRAC, rel=0.25)
    b, a = _heldout(out, "fuel", "before"), _heldout(out, "fuel", "after")
    assert a["mae"] < 0.5 * b["mae"], (b, a)


def test_control_adds_no_effect(home):
    out = _diagnose("control")
    assert out["effects"] == [], _said(out)
    assert out["plant"] is None


def test_bad_input(home):
    runner = CliRunner()
    r = runner.invoke(app, ["diagnose", "--plant", "nope", "--dataset", "planted"])
    assert r.exit_code != 0 and "nope" in r.output
    r = runner.invoke(app, ["diagnose", "--plant", "nominal", "--dataset", "planted", "--target", "torque"])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and r.output.startswith("error:") and "torque" in r.output
    for bad in (["--refit", "maybe"], ["--max-effects", "-1"], ["--min-gain", "2"]):
        r = runner.invoke(app, ["diagnose", "--plant", "nominal", "--dataset", "planted", *bad])
        assert r.exit_code == 2 and r.output.startswith("error:") and bad[0] in r.output, (bad, r.output)
    r = runner.invoke(app, ["diagnose", "--plant", "nominal@v1", "--dataset", "planted", "--heldout", "nosuch"])
    assert r.exit_code == 2 and "nosuch" in r.output and "--heldout" in r.output


# ------------------------------------------------------------------ the hybrid plant before / after
HYB_SPLIT = "train=udds;validation=hwfet;test=wltc"
HYB_FEATURES = "coolant=eng_speed_rpm,eng_torque_nm,coolant_dynamic_c;fuel=eng_speed_rpm,eng_torque_nm,coolant_temp_c"


@pytest.fixture(scope="module")
def hybrid(home):
    """A hybrid parent plant: the nominal physics + small MLP residual models fitted (fit-residual, a
    small budget) on the planted logs, whose residual holds the planted effects; then diagnosed."""
    import shutil
    runner = CliRunner()
    d = home / "hyb"
    d.mkdir()
    files = []
    for i, (cy, *_rest) in enumerate(PIECES):  # test ids name their cycle, for fit-residual's split
        files.append(str(shutil.copy(home / f"planted_{i}.parquet", d / f"{cy}_{i}.parquet")))
    r = runner.invoke(app, ["ingest", *files, "--name", "hyb", "--rate-hz", "1", "--json"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["fit-residual", "--dataset", "hyb", "--base-plant", "nominal@v1", "--name", "hyb",
                            "--model", "mlp", "--max-epochs", "8", "--features", HYB_FEATURES, "--split", HYB_SPLIT,
                            "--history", "off", "--json"])
    assert r.exit_code == 0, r.output
    parent = json.loads(r.stdout)
    r = runner.invoke(app, ["diagnose", "--plant", "hyb@v1", "--dataset", "hyb", "--target", "fuel", "--heldout",
                            "wltc_3", "--max-effects", "3", "--json"])
    assert r.exit_code == 0, r.output
    return parent, json.loads(r.stdout)


def test_hybrid_refit_on_the_diagnosed_physics(hybrid):
    from phevcal.plant.artifact import read_plant
    from phevcal.tracking import Store
    parent, out = hybrid
    h = out["hybrid"]
    assert h["status"] == "refit" and h["split"] == HYB_SPLIT and h["split_source"] == f"fit run {parent['run_id']}"
    # the new plant carries re-fitted models: same family / features / history, new weights
    old, new = read_plant("hyb@v1"), read_plant(f"hyb@{out['plant']['version']}")
    for t in ("coolant", "fuel"):
        same = ("family", "features", "n_history", "gated", "use_history", "streaming", "target", "guard")
        assert {k: new["residual_specs"][t].get(k) for k in same} == {k: old["residual_specs"][t].get(k) for k in same}
        assert (new["manifest"]["files"][f"residual/{t}/model.json"]
                != old["manifest"]["files"][f"residual/{t}/model.json"])
    assert new["lineage"]["residual_refit"]["mode"] == "same" and new["lineage"]["parent_plant"] == "hyb@v1"
    assert new["metrics"]["parent_residual_fit"]["comparison"] == old["metrics"]["comparison"]
    # full hybrid (physics + residual) per target and test, before (old plant) and after (new plant)
    hyb = [e for e in out["errors"] if e["model"] == "hybrid"]
    assert {(e["target"], e["stage"]) for e in hyb} == {(t, s) for t in ("coolant", "fuel") for s in ("before", "after")}
    assert {e["test"] for e in hyb if e["split"] == "held_out"} == {"wltc_1", "wltc_3"}
    for test in ("wltc_1", "wltc_3"):
        b = [e for e in hyb if e["target"] == "fuel" and e["test"] == test and e["stage"] == "before"][0]
        a = [e for e in hyb if e["target"] == "fuel" and e["test"] == test and e["stage"] == "after"][0]
        assert a["mae"] < b["mae"] and a["unit"] == "g/s", (b, a)
    # what is left for the learned model: the traced effects take most of the fuel residual away
    left = h["residual_left"]["fuel"]["held_out"]
    assert left["residual_energy_left_share"] < 0.5 and left["physics_residual_rms_after"] < left["physics_residual_rms_before"]
    st = Store()
    keys = {m["key"] for m in st.get_run(out["run_id"])["metrics"]}
    st.close()
    assert "fuel/wltc_3/after/hybrid/mae" in keys and "hybrid/fuel/held_out/residual_energy_left_share" in keys
    # the hybrid's plots before/after, next to the physics' residual plots
    assert {Path(f).name for f in out["figures"]} >= {"residual_fuel.png", "hybrid_fuel.png", "hybrid_coolant.png"}
    assert all(Path(f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in out["figures"])


def test_hybrid_refit_none_carries_the_models_over(hybrid):
    from phevcal.plant.artifact import read_plant
    r = CliRunner().invoke(app, ["diagnose", "--plant", "hyb@v1", "--dataset", "hyb", "--target", "electrical",
                                 "--heldout", "wltc_3", "--max-effects", "1", "--refit", "none", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["hybrid"]["status"].startswith("not refit") and not [e for e in out["errors"] if e["model"] == "hybrid"]
    old, new = read_plant("hyb@v1"), read_plant(f"hyb@{out['plant']['version']}")
    assert new["manifest"]["files"]["residual/fuel/model.json"] == old["manifest"]["files"]["residual/fuel/model.json"]
    assert new["lineage"]["residual_refit"] == {"mode": "none", "carried_over": True}
