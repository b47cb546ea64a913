"""The SIL controller rebuilds the agents' observations from CAN signals like the training env does."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.sil.agents import ObservationBuilder, env_defaults
from phevcal.sil.bench import load_trace, preview_windows
from phevcal.sil.dbc import Codec, load_dbc, quantise_state
from phevcal.sil.plants import make_plant


@pytest.mark.parametrize("strategy", ["rl-ecms", "rl"])
def test_observation_from_can_equals_env_observation(tmp_path, strategy):
    from phevcal.cycles import load_cycle
    from phevcal.env.envs import ConventionalRLEnv, RLECMSEnv

    c = load_cycle("wltc")
    p = tmp_path / "c.csv"
    p.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{v:.4f}\n" for t, v in zip(c.time_s[:200], c.speed_mps[:200])))
    plant = make_plant("quasi-static")
    _, t, v, a, rem = load_trace(str(p), 1.0)
    demand = plant.demand_kw(v, a)
    cls = RLECMSEnv if strategy == "rl-ecms" else ConventionalRLEnv
    env = cls(plant.handle.make(1.0), plant.veh, v, a, demand_kw=demand, soc_target_frac=0.34,
              candidates=plant.candidates)
    obs_env, _ = env.reset(options={"soc0_frac": 0.34})
    builder = ObservationBuilder(strategy, 0.34, 1.0)
    n_prev, dt_prev = builder.preview
    vfx = preview_windows(v, n_prev, max(1, int(round(dt_prev))))
    codec = Codec(load_dbc())
    worst = 0.0
    prev = {"eng_power_kw": 0.0, "eng_on": False, "mode": 0, "soc_frac": 0.34}
    rng = np.random.default_rng(0)
    for k in range(v.size):
        state = {"speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": demand[k],
                 "eng_power_kw": prev["eng_power_kw"], "soc_frac": prev["soc_frac"], "coolant_temp_c": 90.0,
                 "remaining_distance_m": rem[k], "eng_on": prev["eng_on"], "mode": prev["mode"]}
        obs_can = builder(quantise_state(codec, k, t[k], state, vfx[k], dt_prev))
        worst = max(worst, float(np.max(np.abs(obs_can - obs_env))))
        act = rng.uniform(0.8, 1.6) if strategy == "rl-ecms" else rng.uniform(0, 40)
        obs_env, _, term, _, info = env.step(np.array([act], np.float32))
        lo = env.last_out
        prev = {"eng_power_kw": float(np.asarray(lo["eng_power_kw"]).reshape(-1)[0]), "eng_on": False, "mode": 0,
                "soc_frac": float(np.asarray(lo["soc_frac"]).reshape(-1)[0])}
        if term:
            break
    # normalised observation: DBC quanta (SOC 2e-5 -> 4e-4 after /0.05; powers 0.01 kW; speeds 1e-3 m/s)
    assert worst <= 1e-3, worst
    assert k == v.size - 1


def test_env_defaults_are_read_from_the_env():
    d = env_defaults()
    assert d["n_fx"] >= 1 and d["t_fx_s"] > 0 and d["t_avg_s"] > 0


@pytest.mark.parametrize("strategy,decision_s", [("rl", 1.0), ("rl-ecms", 3.0)])
def test_agent_through_the_dbc_matches_evaluate(tmp_path, monkeypatch, strategy, decision_s):
    """In-process, through the DBC encode/decode (no bus): the agent's run equals phevcal evaluate's
    run_agent within the tolerance -- conventional RL's engine-power command and a held action included."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "home"))
    from phevcal import refs
    from phevcal.cycles import load_cycle
    from phevcal.env.agents import TrainConfig, save_agent, train
    from phevcal.sil import reference, result

    c = load_cycle("us06")
    p = tmp_path / "c.csv"
    p.write_text("time_s,speed_mps\n" + "".join(f"{t:g},{v:.4f}\n" for t, v in zip(c.time_s[:80], c.speed_mps[:80])))
    plant = make_plant("quasi-static")
    cfg = TrainConfig(strategy=strategy, cycle=str(p), episodes=1, buffer_size=300, net_arch=[16, 16],
                      decision_s=decision_s)
    save_agent(train(cfg, plant.handle, work_dir=tmp_path / "w"), cfg, plant.handle,
               refs.kind_root("agents") / "a" / "v1")
    _, t, v, a, rem = load_trace(str(p), 1.0)
    spec = f"{strategy}:a"
    off = reference.offline(plant, spec, t, v, a, rem)
    q = reference.quantised(plant, spec, t, v, a, rem, Codec(load_dbc()), "quasi-static")
    d = result.difference(q, off, 1.0)
    assert d["soc_max_abs"] <= result.TOLERANCE["soc_max_abs"]
    assert d["fuel_rel"] is None or d["fuel_rel"] <= 0.02
    assert np.sum(off["fuel_rate_gps"]) > 0  # the engine ran: the comparison is not 0 == 0
    if strategy == "rl-ecms":  # the action is held for decision_s = 3 steps
        lam = q["cmd_value"]
        k = np.arange(lam.size)
        assert np.all(lam == lam[k - k % 3])
