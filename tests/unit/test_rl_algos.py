"""Fig. 16 algorithms (DDPG, DQN with a discretised action, PPO) and validation-cycle model choice."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control import analytic
from phevcal.env.agents import TrainConfig, action_bins, load_agent, save_agent, selection_key, train
from phevcal.evaluate.plants import PlantHandle
from phevcal.evaluate.rollout import QuasiStaticPlant


def _csv(tmp, name, lo, hi):
    from phevcal.cycles import load_cycle
    c = load_cycle("nedc")
    p = tmp / f"{name}.csv"
    t, v = c.time_s[lo:hi] - c.time_s[lo], c.speed_mps[lo:hi]
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{a:g},{b:.4f}" for a, b in zip(t, v)))
    return str(p)


@pytest.fixture(scope="module")
def cycles(tmp_path_factory):
    d = tmp_path_factory.mktemp("cyc")
    return _csv(d, "train", 0, 201), _csv(d, "val", 790, 991)


def _handle():
    veh = analytic.vehicle()
    return PlantHandle("analytic", "quasi-static", veh,
                       lambda dt, batch=None: QuasiStaticPlant(veh, dt, candidates=analytic.evaluate_candidates),
                       "a" * 64, candidates=analytic.evaluate_candidates, demand_fn=analytic.demand_kw,
                       soc_dot=analytic.soc_dot_per_s, power_feasible=analytic.power_feasible)


def _cfg(cyc, **kw):
    base = dict(cycle=cyc, episodes=2, decision_s=5.0, buffer_size=5000, checkpoint_every=1, batch_size=32,
                soc_target_frac=0.5, learning_starts_episodes=0.5)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo,cls", [("ddpg", "DDPG"), ("dqn", "DQN"), ("ppo", "PPO")])
def test_algorithms_train_save_and_act_in_range(cycles, tmp_path, algo, cls):
    cfg = _cfg(cycles[0], algo=algo, batch_size=16)
    r = train(cfg, _handle(), work_dir=tmp_path / "w")
    assert type(r["model"]).__name__ == cls
    assert len(r["curve"]) == 2 and all(np.isfinite(x["return"]) for x in r["curve"])
    man = save_agent(r, cfg, _handle(), tmp_path / "agent" / "v1")
    assert man["algo"] == algo and man["action_low"] == 0.5 and man["action_high"] == 2.0
    pol = load_agent(tmp_path / "agent" / "v1", _handle())
    a = np.asarray(pol(np.zeros(man["observation_dim"], np.float32)), float).reshape(-1)
    assert a.size == 1 and 0.5 <= a[0] <= 2.0
    if algo == "dqn":   # a discretised lambda: one of the bin values
        assert np.min(np.abs(action_bins(0.5, 2.0, cfg.dqn_bins) - a[0])) < 1e-6


def test_dqn_same_seed_same_curve_other_seed_differs(cycles, tmp_path):
    a = train(_cfg(cycles[0], algo="dqn", episodes=3), _handle(), work_dir=tmp_path / "a")["curve"]
    b = train(_cfg(cycles[0], algo="dqn", episodes=3), _handle(), work_dir=tmp_path / "b")["curve"]
    c = train(_cfg(cycles[0], algo="dqn", episodes=3, seed=5), _handle(), work_dir=tmp_path / "c")["curve"]
    assert [x["return"] for x in a] == [x["return"] for x in b]
    assert [x["return"] for x in a] != [x["return"] for x in c]


def test_selection_prefers_charge_sustaining_then_least_fuel():
    cs_bad = {"val_charge_sustaining": True, "val_corrected_l_per_100km": 6.5, "val_max_soc_dev_frac": 0.01}
    cs_good = {"val_charge_sustaining": True, "val_corrected_l_per_100km": 5.9, "val_max_soc_dev_frac": 0.015}
    ev = {"val_charge_sustaining": False, "val_corrected_l_per_100km": 4.0, "val_max_soc_dev_frac": 0.15}
    ev2 = {"val_charge_sustaining": False, "val_corrected_l_per_100km": 4.0, "val_max_soc_dev_frac": 0.05}
    order = sorted([ev, cs_bad, ev2, cs_good], key=selection_key, reverse=True)
    assert order == [cs_good, cs_bad, ev2, ev]


def test_validation_cycle_scores_recorded_and_selected(cycles, tmp_path):
    cfg = _cfg(cycles[0], episodes=3, val_cycles=[cycles[1]], cs_tol_frac=0.02)
    r = train(cfg, _handle(), work_dir=tmp_path / "v")
    assert len(r["evals"]) == 3
    for e in r["evals"]:
        (v,) = e["val"]
        assert v["cycle"] == cycles[1] and np.isfinite(v["corrected_l_per_100km"])
        assert e["val_charge_sustaining"] == (abs(v["final_soc_frac"] - 0.5) <= 0.02)
    best = max(r["evals"], key=selection_key)
    assert r["selected"] == best
    man = save_agent(r, cfg, _handle(), tmp_path / "agent" / "v1")
    assert "validation cycles" in man["selection"]
    assert not (tmp_path / "agent" / "v1" / "checkpoints").exists()
    # --keep-checkpoints: every evaluated policy is kept, and the selected one is among them
    cfg2 = _cfg(cycles[0], episodes=3, val_cycles=[cycles[1]], keep_checkpoints=True)
    r2 = train(cfg2, _handle(), work_dir=tmp_path / "v2")
    save_agent(r2, cfg2, _handle(), tmp_path / "agent2" / "v1")
    kept = sorted(p.name for p in (tmp_path / "agent2" / "v1" / "checkpoints").iterdir())
    assert kept == ["after-1.zip", "after-2.zip", "after-3.zip"]
