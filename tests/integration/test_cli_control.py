"""phevcal evaluate / train-agent / agents end to end through the CLI (small budgets)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from phevcal.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    return tmp_path_factory.mktemp("home")


@pytest.fixture(autouse=True)
def _env(home, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(home))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory):
    from phevcal.cycles import load_cycle
    c = load_cycle("wltc")
    p = tmp_path_factory.mktemp("cyc") / "wltc_low_240s.csv"
    n = 241
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{t:g},{v:.4f}" for t, v in zip(c.time_s[:n], c.speed_mps[:n])))
    return str(p)


def _json(res):
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_evaluate_table5_fields_on_a_csv_trace(short_csv):
    res = runner.invoke(app, ["evaluate", "--plant", "physics", "--cycle", short_csv, "--strategies", "dp,ecms,a-ecms,rb",
                              "--train-cycle", short_csv, "--dp-soc-step", "0.002", "--json"])
    out = _json(res)
    recs = {r["strategy"]: r for r in out["results"]}
    assert set(recs) == {"dp", "ecms", "a-ecms", "rb"}
    for r in recs.values():
        for k in ("final_soc_frac", "fuel_l", "fuel_l_per_100km", "corrected_fuel_l_per_100km", "engine_starts",
                  "fuel_savings_pct", "electric_energy_kwh_per_100km", "unmet_demand_kwh", "limit_violation_steps"):
            assert k in r
        assert r["cycle"] == "wltc_low_240s" and r["seed"] is None
        assert r["fuel_l"] >= 0
    assert recs["rb"]["fuel_savings_pct"] == 0.0
    assert abs(recs["dp"]["final_soc_frac"] - 0.34) < 0.01
    assert out["meta"]["eta_ref"] == pytest.approx(0.393, abs=0.01)


def test_evaluate_bad_input_is_one_line(short_csv):
    res = runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "dp,magic"])
    assert res.exit_code == 2 and "unknown strategy" in res.stderr and "\n" not in res.stderr.strip()
    res = runner.invoke(app, ["evaluate", "--cycle", "nope", "--strategies", "rb"])
    assert res.exit_code != 0 and "nope" in res.stderr
    res = runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "rb", "--soc0", "1.2"])
    assert res.exit_code == 2 and "SOC" in res.stderr
    res = runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "rl-ecms"])
    assert res.exit_code == 2 and "train-agent" in res.stderr
    # state noise only exists for the RL agents: asking it of model-based strategies alone is refused
    res = runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "rb,dp", "--disturbance", "10"])
    assert res.exit_code == 2 and "--disturbance" in res.stderr and "rl-ecms" in res.stderr


def test_train_evaluate_agent_and_refuse_other_plant(short_csv, home):
    res = runner.invoke(app, ["train-agent", "--plant", "physics", "--strategy", "rl-ecms", "--cycle", short_csv,
                              "--episodes", "2", "--decision-s", "10", "--buffer-size", "5000", "--seeds", "0,1",
                              "--json"])
    out = _json(res)
    assert len(out["agents"]) == 2
    a0 = out["agents"][0]
    assert a0["episodes"] == 2 and len(a0["curve"]) == 2 and a0["path"].endswith("v1")
    man = json.loads(open(a0["path"] + "/manifest.json").read())
    assert man["plant"]["ref"] == "physics" and man["config"]["gamma"] == 0.995
    assert man["config"]["net_arch"] == [200, 150, 100, 50] and man["config"]["policy_delay"] == 4
    assert man["selected"]["after_episode"] == 2 and len(a0["evaluations"]) == 1
    res = runner.invoke(app, ["evaluate", "--plant", "physics", "--cycle", short_csv, "--strategies", "rl-ecms,rb",
                              "--disturbance", "20", "--json"])
    ev = _json(res)
    rl = [r for r in ev["results"] if r["strategy"] == "rl-ecms"]
    assert sorted({r["seed"] for r in rl}) == [0, 1]
    dist = [r for r in rl if r.get("disturbance_pct") == 20.0]
    assert len(dist) == 2 and all("ice_power_fluctuation_pct" in r and "fuel_change_pct" in r for r in dist)
    summ = [s for s in ev["summary"] if s["strategy"] == "rl-ecms" and s["disturbance_pct"] is None][0]
    assert summ["n"] == 2 and "std" in summ["corrected_fuel_l_per_100km"]
    # the agent was trained on 'physics': evaluating it on another plant is refused
    res = runner.invoke(app, ["evaluate", "--plant", "quasi-static", "--cycle", short_csv, "--strategies", "rl-ecms",
                              "--agent", a0["name"]])
    assert res.exit_code == 2 and "trained on plant" in res.stderr
    res = runner.invoke(app, ["agents", "list", "--json"])
    names = {a["name"] for a in _json(res)["agents"]}
    assert a0["name"] in names


def test_train_bad_tau_writes_nothing(short_csv, home):
    res = runner.invoke(app, ["train-agent", "--cycle", short_csv, "--tau", "99", "--episodes", "1", "--name", "badtau"])
    assert res.exit_code == 2 and "tau" in res.stderr
    assert not (home / "agents" / "badtau").exists()
    res = runner.invoke(app, ["train-agent", "--strategy", "dqn", "--episodes", "1"])
    assert res.exit_code == 2 and "strategy" in res.stderr


def test_train_algo_recorded_and_validation_choice(short_csv, home, tmp_path):
    from phevcal.cycles import load_cycle
    c = load_cycle("nedc")
    val = tmp_path / "nedc_first_200s.csv"
    val.write_text("time_s,speed_mps\n" + "\n".join(f"{t:g},{v:.4f}" for t, v in zip(c.time_s[:201], c.speed_mps[:201])))
    res = runner.invoke(app, ["train-agent", "--plant", "physics", "--strategy", "rl-ecms", "--cycle", short_csv,
                              "--algo", "dqn", "--episodes", "2", "--decision-s", "10", "--buffer-size", "5000",
                              "--checkpoint-every", "1", "--val-cycles", str(val), "--name", "dqnval", "--json"])
    out = _json(res)
    (a,) = out["agents"]
    assert a["config"]["algo"] == "dqn" and a["name"] == "dqnval"
    assert len(a["evaluations"]) == 2 and all("val_corrected_l_per_100km" in e for e in a["evaluations"])
    from phevcal.tracking import Store
    st = Store()
    run = [r for r in st.list_runs("train-agent") if r["params"]["name"] == "dqnval"][0]
    assert run["params"]["algo"] == "dqn"
    keys = {m["key"] for m in st.get_run(run["id"])["metrics"]}
    assert {"return", "fuel_l", "final_soc_frac", "val_corrected_l_per_100km"} <= keys
    st.close()
    # the DQN agent evaluates through the same command (its discrete action mapped back to lambda)
    res = runner.invoke(app, ["evaluate", "--plant", "physics", "--cycle", short_csv, "--strategies", "rl-ecms",
                              "--agent", "dqnval", "--json"])
    (r,) = _json(res)["results"]
    assert r["strategy"] == "rl-ecms" and r["fuel_l"] >= 0


def test_train_bad_algo_and_val_cycle_equal_to_training(short_csv, home):
    res = runner.invoke(app, ["train-agent", "--cycle", short_csv, "--algo", "sac", "--episodes", "1", "--name", "x1"])
    assert res.exit_code == 2 and "algorithm" in res.stderr and not (home / "agents" / "x1").exists()
    res = runner.invoke(app, ["train-agent", "--cycle", "nedc", "--val-cycles", "nedc", "--episodes", "1",
                              "--name", "x2"])
    assert res.exit_code == 2 and "validation cycle" in res.stderr and not (home / "agents" / "x2").exists()


def test_evaluate_dp_with_start_cost(short_csv, home):
    base = _json(runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "dp", "--json"]))["results"][0]
    res = _json(runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "dp", "--dp-start-cost-g",
                                    "3", "--json"]))["results"][0]
    assert base["dp_start_cost_g"] is None and res["dp_start_cost_g"] == 3.0
    assert res["engine_starts"] < base["engine_starts"]
    assert abs(res["final_soc_frac"] - 0.34) < 0.005
    auto = _json(runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "dp", "--dp-start-cost-g",
                                     "auto", "--json"]))["results"][0]
    assert 0.1 < auto["dp_start_cost_g"] < 0.3          # 3 kJ of start energy at eta_ref 0.39
    bad = runner.invoke(app, ["evaluate", "--cycle", short_csv, "--strategies", "dp", "--dp-start-cost-g", "lots"])
    assert bad.exit_code == 2 and "--dp-start-cost-g" in bad.stderr


def test_train_name_template_gives_each_agent_its_name(short_csv, home):
    """--name with {tau}/{seed} (how a pipeline's fan-out names one agent per task) is filled per agent."""
    res = runner.invoke(app, ["train-agent", "--cycle", short_csv, "--episodes", "1", "--decision-s", "10",
                              "--buffer-size", "5000", "--tau", "1.5,3", "--name", "sw-tau{tau}-s{seed}", "--json"])
    out = _json(res)
    assert [a["name"] for a in out["agents"]] == ["sw-tau1.5-s0", "sw-tau3-s0"]
    assert all((home / "agents" / a["name"] / "v1").is_dir() for a in out["agents"])
