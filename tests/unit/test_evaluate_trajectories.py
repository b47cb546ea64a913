"""evaluate returns the per-step trajectories its scores came from; the report's Fig. 18 draws λ only
for the strategies that have one (ECMS, A-ECMS, RL-ECMS), over the whole cycle, and Fig. 20 gets
engine speed and torque for the RL strategies too."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from phevcal.control import analytic
from phevcal.evaluate.compare import evaluate
from phevcal.evaluate.plants import PlantHandle
from phevcal.evaluate.rollout import QuasiStaticPlant
from phevcal.report import figures as F
from phevcal.report.sections import fig18_panels, trajectory_records

N_STEPS = 300


class _ConstantPolicy:
    """A stand-in for a trained agent: always the same action (λ for RL-ECMS, engine kW for RL)."""

    def __init__(self, strategy, action, seed, obs_dim):
        self.action = action
        self.manifest = {"strategy": strategy, "observation_dim": obs_dim, "ref": f"fake-{strategy}-{seed}",
                         "config": {"seed": seed, "tau": 3.0, "decision_s": 5.0}}

    def __call__(self, obs):
        return np.array([self.action], np.float32)


def _handle():
    veh = analytic.vehicle()
    return PlantHandle("analytic", "quasi-static", veh,
                       lambda dt, batch=None: QuasiStaticPlant(veh, dt, candidates=analytic.evaluate_candidates),
                       "0" * 64, candidates=analytic.evaluate_candidates, demand_fn=analytic.demand_kw,
                       soc_dot=analytic.soc_dot_per_s, power_feasible=analytic.power_feasible)


@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory):
    from phevcal.cycles import load_cycle
    c = load_cycle("wltc")
    p = tmp_path_factory.mktemp("cyc") / "wltc_part.csv"
    n = N_STEPS + 1
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(c.time_s[:n], c.speed_mps[:n])))
    return str(p)


@pytest.fixture(scope="module")
def res(short_cycle):
    agents = {"rl-ecms": [_ConstantPolicy("rl-ecms", 1.3, 0, 9), _ConstantPolicy("rl-ecms", 0.8, 1, 9)],
              "rl": [_ConstantPolicy("rl", 20.0, 0, 3)]}
    calls = []
    out = evaluate(_handle(), short_cycle, ["dp", "ecms", "a-ecms", "rb", "rl-ecms", "rl"], soc0_frac=0.5,
                   soc_target_frac=0.5, dp_soc_step_frac=0.002, dp_soc_band_frac=0.05, dp_controls=41,
                   agents=agents, aecms_params={"lam0": 1.0, "kp": 5.0, "ki": 0.1}, disturbances=[10],
                   progress=lambda what, done, total: calls.append((what, done, total)))
    out["progress_calls"] = calls
    return out


def test_progress_names_each_run_and_what_it_does(res):
    calls = res["progress_calls"]
    last = {}
    for what, done, total in calls:
        assert total == N_STEPS and 0 <= done <= total
        last[what] = done
    driving = [w for w in last if "driving" in w or "noise" in w]
    assert len(driving) == len(res["results"]) == 10     # 4 model-based, 3 agents, 3 disturbed runs
    assert all(last[w] == N_STEPS for w in driving)      # every run drove the whole cycle
    assert "[1/10] dp: solving the dynamic programme" in last and "[2/10] ecms: offline-optimal constant λ" in last
    assert "[6/10] rl-ecms seed 0, 10 % state noise" in last and "[7/10] rl-ecms seed 1: driving wltc_part" in last
    assert "[10/10] rl seed 0, 10 % state noise" in last


def test_evaluate_returns_one_trajectory_per_record_with_the_scored_numbers(res):
    trajs = res["trajectories"]
    assert [(t["strategy"], t["seed"], t["disturbance_pct"]) for t in trajs] == \
        [(r["strategy"], r["seed"], r.get("disturbance_pct")) for r in res["results"]]
    for t, r in zip(trajs, res["results"]):
        ch = t["channels"]
        assert t["n_steps"] == N_STEPS
        for key in ("time_s", "veh_speed_mps", "soc_frac", "coolant_temp_c", "fuel_rate_gps", "eng_power_kw",
                    "bat_power_kw", "eng_speed_rpm", "eng_torque_nm"):
            assert len(ch[key]) == N_STEPS, (t["strategy"], key)
        assert ch["time_s"][0] == 0 and ch["time_s"][-1] == pytest.approx((N_STEPS - 1) * t["dt_s"])
        # the trajectory is what the score was computed from
        assert sum(ch["fuel_rate_gps"]) * t["dt_s"] == pytest.approx(r["fuel_g"], rel=1e-4, abs=1e-3)
        assert ch["soc_frac"][-1] == pytest.approx(r["final_soc_frac"], abs=1e-5)
        # λ only where the strategy has an equivalence factor
        assert ("lambda" in ch) == (t["strategy"] in ("ecms", "a-ecms", "rl-ecms")), t["strategy"]
    rl = [t for t in trajs if t["strategy"] == "rl-ecms" and not t["disturbance_pct"]]
    assert [(min(t["channels"]["lambda"]), max(t["channels"]["lambda"])) for t in rl] == \
        [pytest.approx((1.3, 1.3)), pytest.approx((0.8, 0.8))]
    # RL strategies carry engine speed and torque (Fig. 20), with the engine running somewhere
    conv = next(t for t in trajs if t["strategy"] == "rl")
    assert max(conv["channels"]["eng_speed_rpm"]) > 0 and conv["channels"]["p_eng_req_kw"][0] == 20.0
    json.dumps(trajs)                                          # plain JSON


def test_fig18_lambda_panel_holds_exactly_the_ecms_family_over_the_whole_cycle(res):
    recs = [t for t in trajectory_records({"trajectories": res["trajectories"]}) if not t["disturbance_pct"]]
    panels = dict(fig18_panels(recs))
    lam = panels["equivalence factor λ [-]"]
    assert sorted(lam) == ["a-ecms", "ecms", "rl-ecms (seed 0)", "rl-ecms (seed 1)"]
    assert sorted(panels["SOC [-]"]) == sorted(["dp", "ecms", "a-ecms", "rb", "rl-ecms (seed 0)",
                                                "rl-ecms (seed 1)", "rl (seed 0)"])
    fig = F.trajectory_fig(list(panels.items()), title="t", provenance="p")
    ax = next(a for a in fig.axes if a.get_ylabel().startswith("equivalence"))
    drawn = {ln.get_label(): ln.get_xdata() for ln in ax.get_lines()}
    assert sorted(drawn) == sorted(lam)
    for x in drawn.values():
        assert len(x) == N_STEPS and x[0] == 0 and x[-1] == pytest.approx(N_STEPS - 1)
    # a line has the same colour in every panel
    soc_ax = next(a for a in fig.axes if a.get_ylabel() == "SOC [-]")
    col = {ln.get_label(): ln.get_color() for ln in soc_ax.get_lines()}
    assert all(col[ln.get_label()] == ln.get_color() for ln in ax.get_lines())
    assert len(set(col.values())) == len(col)
    F.plt().close(fig)


def test_old_style_traces_do_not_draw_a_lambda_that_is_not_one():
    """Results recorded by the earlier pipeline adapter: dp/rb carried a short 'lambda', RL-ECMS its
    per-decision actions: neither is drawn against the per-step time axis."""
    t = list(range(0, 600, 2))
    old = {"trajectories": {"dp": {"time_s": t, "soc_frac": [0.3] * 300, "lambda": [1.0] * 175},
                            "rl-ecms (seed 0)": {"time_s": t, "soc_frac": [0.3] * 300, "lambda": [1.1] * 60},
                            "a-ecms": {"time_s": t, "soc_frac": [0.3] * 300, "lambda": [1.2] * 300}}}
    panels = dict(fig18_panels(trajectory_records(old)))
    assert list(panels["equivalence factor λ [-]"]) == ["a-ecms"]
    assert len(panels["SOC [-]"]) == 3


def test_cli_leaves_traces_out_of_json_unless_asked(tmp_path, monkeypatch):
    from phevcal.cli.main import app
    from phevcal.cycles import load_cycle
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path))
    monkeypatch.setenv("PHEVCAL_DB", str(tmp_path / "phevcal.db"))
    c = load_cycle("wltc")
    p = tmp_path / "c.csv"
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(c.time_s[:61], c.speed_mps[:61])))
    base = ["evaluate", "--plant", "quasi-static", "--cycle", str(p), "--strategies", "rb,ecms", "--json"]
    r = CliRunner().invoke(app, base)
    assert r.exit_code == 0, r.output
    assert "trajectories" not in json.loads(r.stdout)
    r = CliRunner().invoke(app, base + ["--traces"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert [t["strategy"] for t in doc["trajectories"]] == ["rb", "ecms"]
    assert "lambda" in doc["trajectories"][1]["channels"] and "lambda" not in doc["trajectories"][0]["channels"]
    assert len(doc["trajectories"][0]["channels"]["eng_speed_rpm"]) == 60


def test_pipeline_evaluate_stage_asks_for_the_traces():
    from phevcal.pipeline.stages import STAGES, Artifact
    ups = {"plant": Artifact("plant", "p@v1", "", "0")}
    assert "--traces" in STAGES["evaluate"].argv({"cycle": "wltc"}, ups)
    assert "--traces" not in STAGES["evaluate"].argv({"cycle": "wltc", "traces": False}, ups)
