"""phevcal export: the plant FMU runs in fmpy and matches the in-process plant; ONNX export of a
hybrid plant's residual models and an agent's policy; existing output directory refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

torch = pytest.importorskip("torch")
fmpy = pytest.importorskip("fmpy")
torch.set_num_threads(1)
runner = CliRunner()
N_STEPS = 120  # the first 2 minutes of the WLTC (the engine starts, coolant and SOC move)


@pytest.fixture(autouse=True)
def _home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("PHEVCAL_DB", raising=False)


@pytest.fixture
def hybrid(tmp_path):
    """A small hybrid plant artifact: paper_phev physics + an LSTM coolant and an MLP fuel residual."""
    from phevcal.plant import save_plant
    from phevcal.residual.estimators import make_estimator
    from phevcal.residual.model import ResidualModel
    from phevcal.vehicles import load_vehicle

    rng = np.random.default_rng(0)
    X = np.stack([2000 + 600 * rng.normal(size=300), 85 + 5 * rng.normal(size=300)], axis=1)
    y = 1e-3 * (X[:, 0] - 2000) + 0.02 * (X[:, 1] - 85)
    cool = ResidualModel(make_estimator("lstm", hidden_size=4, max_epochs=2), ["eng_speed_rpm", "coolant_dynamic_c"],
                         3, "coolant", unit="degC").fit([(X, y, None)])
    fuel = ResidualModel(make_estimator("mlp", hidden_layer_sizes=(6,), max_epochs=4),
                         ["eng_speed_rpm", "coolant_temp_c"], 2, "fuel", gated=True, unit="g/s")
    fuel.fit([(X, 0.1 * y, np.ones(300, bool))])
    r = save_plant("toyhyb", load_vehicle("paper_phev"), residuals={"coolant": cool, "fuel": fuel})
    return r["path"]


def _commands(handle, n):
    """Rule-based commands over the first n WLTC steps and the in-process plant's outputs."""
    from phevcal.control.strategies import RuleBasedAdapter
    from phevcal.cycles import load_cycle
    from phevcal.evaluate.rollout import cycle_steps, default_demand_fn

    v, a = cycle_steps(load_cycle("wltc"), 1.0)
    v, a = v[:n], a[:n]
    dem = default_demand_fn(handle.veh)(v, a)
    plant = handle.make(1.0)
    plant.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0)
    rb = RuleBasedAdapter(handle.veh, soc_target_frac=0.34).reset()
    p, outs, prev = [], [], {}
    for k in range(n):
        q, _ = rb.act({"veh_speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": dem[k],
                       "soc_frac": prev.get("soc_frac", 0.34), "coolant_temp_c": prev.get("coolant_temp_c", 90.0)})
        p.append(float(np.asarray(q).reshape(-1)[0]))
        prev = {k2: float(np.asarray(x).reshape(-1)[0]) for k2, x in plant.step(v[k], a[k], p[-1], None).items()
                if np.asarray(x).dtype.kind in "biuf" and np.size(x) == 1}
        outs.append(prev)
    return v, a, np.array(p), outs


def test_fmu_of_hybrid_plant_matches_in_process(tmp_path, hybrid):
    from phevcal.sil.plants import plant_handle

    out = tmp_path / "fmu"
    r = runner.invoke(app, ["export", "--plant", "toyhyb", "--format", "fmu", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    man = json.loads(r.stdout)
    fmu = out / man["files"][0]["file"]
    units = {v["name"]: v["unit"] for v in man["files"][0]["variables"]}
    assert units["soc_frac"] == "1" and units["fuel_rate_gps"] == "g/s" and units["coolant_temp_c"] == "degC"
    assert units["p_bat_req_kw"] == "kW" and units["speed_mps"] == "m/s" and units["eng_power_kw"] == "kW"
    assert (out / "README.txt").read_text().startswith("This FMU")

    v, a, p, ref = _commands(plant_handle("toyhyb"), N_STEPS)
    inp = np.zeros(N_STEPS, dtype=[("time", float), ("speed_mps", float), ("accel_mps2", float),
                                   ("p_bat_req_kw", float)])
    inp["time"], inp["speed_mps"], inp["accel_mps2"], inp["p_bat_req_kw"] = np.arange(N_STEPS), v, a, p
    res = fmpy.simulate_fmu(str(fmu), start_time=0.0, stop_time=float(N_STEPS), step_size=1.0, output_interval=1.0,
                            input=inp, output=["soc_frac", "fuel_rate_gps", "coolant_temp_c", "eng_power_kw",
                                               "bat_power_kw", "fuel_used_g"])
    for key in ("soc_frac", "fuel_rate_gps", "coolant_temp_c", "eng_power_kw", "bat_power_kw"):
        want = np.array([o[key] for o in ref])
        assert np.max(np.abs(res[key][1:N_STEPS + 1] - want)) <= 1e-9, key
    fuel = np.array([o["fuel_rate_gps"] for o in ref])
    assert fuel.sum() > 1.0 and np.ptp([o["coolant_temp_c"] for o in ref]) > 0  # the check is not vacuous
    assert res["fuel_used_g"][-1] == pytest.approx(fuel.sum(), rel=1e-12)
    # the residual corrections are inside the FMU: its coolant differs from the physics-only plant's
    phys = _commands(plant_handle("physics"), N_STEPS)[3]
    assert np.max(np.abs(res["coolant_temp_c"][1:N_STEPS + 1] - np.array([o["coolant_temp_c"] for o in phys]))) > 1e-3


def test_onnx_export_of_hybrid_plant_and_agent(tmp_path, hybrid):
    from phevcal.env.agents import TrainConfig, save_agent, train
    from phevcal.sil.plants import plant_handle

    h = plant_handle("toyhyb")
    cyc = tmp_path / "c.csv"
    from phevcal.cycles import load_cycle

    c = load_cycle("us06")
    cyc.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{s:.4f}\n" for t, s in zip(c.time_s[:40], c.speed_mps[:40])))
    cfg = TrainConfig(strategy="rl-ecms", cycle=str(cyc), episodes=1, buffer_size=500, net_arch=[16, 16])
    res = train(cfg, h, work_dir=tmp_path / "work")
    from phevcal import refs

    save_agent(res, cfg, h, refs.kind_root("agents") / "tinyagent" / "v1")

    out = tmp_path / "onnx"
    r = runner.invoke(app, ["export", "--plant", "toyhyb", "--format", "onnx", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    man = json.loads(r.stdout)
    kinds = sorted((f["kind"], f.get("target") or f.get("agent")) for f in man["files"])
    assert kinds == [("policy", "tinyagent@v1"), ("residual", "coolant"), ("residual", "fuel")]
    assert all(f["max_abs_error"] <= 1e-5 for f in man["files"])
    assert all((out / f["file"]).exists() for f in man["files"])
    # the exported policy drives the SIL controller like the original agent
    from phevcal.sil.agents import load_onnx_policy, load_policy

    pol, _ = load_policy("tinyagent", h)
    opol, oman = load_onnx_policy(str(out / "policy_tinyagent_v1.onnx"), h)
    obs = np.random.default_rng(1).uniform(-2, 2, size=(50, oman["observation_dim"])).astype(np.float32)
    got = np.array([opol(o).reshape(-1)[0] for o in obs])
    want = np.array([np.asarray(pol(o)).reshape(-1)[0] for o in obs])
    assert np.max(np.abs(got - want)) <= 1e-5 and np.ptp(want) > 1e-4
    # ... and refuses another plant
    from phevcal.errors import PhevcalError

    with pytest.raises(PhevcalError, match="trained on plant"):
        load_onnx_policy(str(out / "policy_tinyagent_v1.onnx"), plant_handle("physics"))


def test_existing_output_dir_and_bad_format(tmp_path):
    out = tmp_path / "exists"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = runner.invoke(app, ["export", "--plant", "physics", "--format", "fmu", "--out", str(out)])
    assert r.exit_code == 2 and "exists" in r.output
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    r = runner.invoke(app, ["export", "--plant", "physics", "--format", "zip", "--out", str(tmp_path / "n")])
    assert r.exit_code == 2 and "unknown export format" in r.output and not (tmp_path / "n").exists()
    r = runner.invoke(app, ["export", "--plant", "physics", "--format", "onnx", "--out", str(tmp_path / "m")])
    assert r.exit_code == 2 and "no residual models and no agents" in r.output and not (tmp_path / "m").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dir left behind
