"""Fig. 16 draws every algorithm found in the store: the pipeline's train-agent steps and the
store's own train-agent runs (``--algo td3|dqn|ddpg|ppo``; no algo = td3), grouped by strategy +
algorithm, mean and spread over seeds, each training run counted once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from phevcal.report import figures as F
from phevcal.report.build import build_report
from phevcal.report.data import collect
from phevcal.report.sections import group_learning_runs, learning_runs


def _curve(seed, level, n=12):
    rng = np.random.default_rng(seed)
    return [float(level * (1 - np.exp(-e / 4)) + rng.normal(0, 1)) for e in range(n)]


def _train_run(st, *, strategy, algo, seed, curve, tau=3.0, path=None):
    params = {"strategy": strategy, "seed": seed, "tau": tau, "episodes": len(curve), "plant": {"ref": "p@v1"}}
    if algo is not None:
        params["algo"] = algo
    rid = st.start_run("train-agent", params, [])
    for e, v in enumerate(curve):
        st.log_metrics(rid, {"return": v, "fuel_l": 1.0}, step=e)
    if path:
        st.log_artifact(rid, "agent", path, "0" * 64)
    st.finish_run(rid, "finished")
    return rid


@pytest.fixture()
def store(tmp_path):
    from phevcal.tracking import Store
    st = Store(tmp_path / "phevcal.db")
    prid = st.start_run("pipeline", {"pipeline": "p"}, [])
    # a pipeline train-agent step fanned out over two seeds (TD3, the agents' config carries no algo)
    agents = [{"name": f"a{s}", "path": str(tmp_path / f"agents/a{s}/v1"), "config": {"strategy": "rl-ecms", "tau": 3.0,
               "seed": s, "episodes": 12}, "curve": [{"episode": e, "return": v} for e, v in enumerate(_curve(s, 50))]}
              for s in (0, 1)]
    res = tmp_path / "train.json"
    res.write_text(json.dumps({"fan_out": [{"item": {"seed": a["config"]["seed"]}, "result": {"agents": [a]}}
                                           for a in agents]}))
    sid = st.start_run("pipeline:train-agent", {"pipeline": "p", "step": "train-rl-ecms", "pipeline_run": prid}, [])
    st.log_params(sid, {"result_path": str(res)})
    st.finish_run(sid, "finished")
    # the store's own train-agent runs: DQN on 3 seeds, DDPG, PPO for conventional RL, one TD3 run of an
    # agent the pipeline step already counts (same path), one without 'algo' (= TD3, conventional RL)
    for s in (0, 1, 2):
        _train_run(st, strategy="rl-ecms", algo="dqn", seed=s, curve=_curve(10 + s, 30))
    _train_run(st, strategy="rl-ecms", algo="ddpg", seed=0, curve=_curve(20, 40))
    _train_run(st, strategy="rl", algo="ppo", seed=0, curve=_curve(30, 20))
    _train_run(st, strategy="rl-ecms", algo="td3", seed=0, curve=_curve(0, 50), path=agents[0]["path"])
    _train_run(st, strategy="rl", algo=None, seed=4, curve=_curve(40, 10))
    st.log_params(prid, {"steps": {"train-rl-ecms": {"stage": "train-agent", "status": "finished", "run_id": sid}}})
    st.finish_run(prid, "finished")
    return st, prid


def test_every_algorithm_in_the_store_gets_a_curve_grouped_over_seeds(store, tmp_path):
    st, prid = store
    data = collect(st, pipeline_run=prid)
    runs = learning_runs(data)
    assert len(runs) == 8                           # the TD3 agent of the pipeline step is counted once
    groups = group_learning_runs(runs)
    assert {k: [r["seed"] for r in g] for k, g in groups.items()} == {
        "rl-ecms TD3": [0, 1], "rl-ecms DQN": [0, 1, 2], "rl-ecms DDPG": [0], "rl PPO": [0], "rl TD3": [4]}
    fig = F.learning_fig({k: [r["points"] for r in g] for k, g in groups.items()}, ylabel="r", title="t",
                         provenance="p")
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert sorted(lines) == sorted(["rl-ecms TD3 (n=2 seeds)", "rl-ecms DQN (n=3 seeds)", "rl-ecms DDPG (n=1 seed)",
                                    "rl PPO (n=1 seed)", "rl TD3 (n=1 seed)"])
    dqn = lines["rl-ecms DQN (n=3 seeds)"].get_ydata()
    assert np.allclose(dqn, np.mean([_curve(10 + s, 30) for s in (0, 1, 2)], axis=0))    # the mean over seeds
    assert len(fig.axes[0].collections) == 2        # a spread band for each group with several seeds
    F.plt().close(fig)
    info = build_report(st, pipeline_run=prid, out_dir=tmp_path / "r")
    sec = next(s for s in info["sections"] if s["id"] == "learning")
    assert sec["filled"] and sec["figures"] == ["fig16_learning"]
    html = (tmp_path / "r" / "report.html").read_text()
    for lab in ("rl-ecms DQN", "rl-ecms DDPG", "rl PPO", "rl TD3"):
        assert f"<td>{lab}</td>" in html


def test_runs_differing_in_tau_are_not_averaged_together(tmp_path):
    from phevcal.tracking import Store
    st = Store(tmp_path / "phevcal.db")
    for tau in (1.5, 4.5):
        _train_run(st, strategy="rl-ecms", algo="td3", seed=0, tau=tau, curve=_curve(1, 10))
    prid = st.start_run("pipeline", {"pipeline": "p"}, [])
    st.log_params(prid, {"steps": {}})
    st.finish_run(prid, "finished")
    groups = group_learning_runs(learning_runs(collect(st, pipeline_run=prid)))
    assert sorted(groups) == ["rl-ecms TD3 τ=1.5", "rl-ecms TD3 τ=4.5"]
