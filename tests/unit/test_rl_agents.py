"""TD3 agents: Table 3 settings reach SB3, same seed -> same learning curve, an interrupted run resumes."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control import analytic
from phevcal.env.agents import TrainConfig, load_agent, save_agent, train
from phevcal.errors import PhevcalError
from phevcal.evaluate.plants import PlantHandle
from phevcal.evaluate.rollout import QuasiStaticPlant


@pytest.fixture(scope="module")
def cyc(tmp_path_factory):
    from phevcal.cycles import load_cycle
    c = load_cycle("nedc")
    p = tmp_path_factory.mktemp("c") / "nedc_200.csv"
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{t:g},{v:.4f}" for t, v in zip(c.time_s[:201], c.speed_mps[:201])))
    return str(p)


def _handle(sha="a" * 64):
    veh = analytic.vehicle()
    return PlantHandle("analytic", "quasi-static", veh,
                       lambda dt: QuasiStaticPlant(veh, dt, candidates=analytic.evaluate_candidates), sha,
                       candidates=analytic.evaluate_candidates, demand_fn=analytic.demand_kw,
                       soc_dot=analytic.soc_dot_per_s, power_feasible=analytic.power_feasible)


def _cfg(cyc, **kw):
    base = dict(cycle=cyc, episodes=3, decision_s=5.0, buffer_size=5000, checkpoint_every=1, batch_size=32,
                soc_target_frac=0.5)
    base.update(kw)
    return TrainConfig(**base)


def test_table3_settings_reach_td3(cyc, tmp_path):
    r = train(_cfg(cyc, episodes=1), _handle(), work_dir=tmp_path / "w")
    m = r["model"]
    assert m.gamma == 0.995 and m.tau == 0.005 and m.policy_delay == 4 and m.target_noise_clip == 0.5
    assert m.learning_rate == 1e-4
    sizes = [l.out_features for l in m.actor.mu if hasattr(l, "out_features")]
    assert sizes[:4] == [200, 150, 100, 50]


def test_same_seed_same_curve_and_resume(cyc, tmp_path):
    a = train(_cfg(cyc), _handle(), work_dir=tmp_path / "a")["curve"]
    b = train(_cfg(cyc), _handle(), work_dir=tmp_path / "b")["curve"]
    assert [x["return"] for x in a] == [x["return"] for x in b]
    # interrupted after one episode (checkpointed), then resumed: three episodes in all
    part = train(_cfg(cyc), _handle(), work_dir=tmp_path / "c", max_episodes_this_call=1)
    assert len(part["curve"]) == 1 and not part["done"]
    rest = train(_cfg(cyc), _handle(), work_dir=tmp_path / "c")
    assert rest["resumed_from"] == 1 and len(rest["curve"]) == 3 and rest["done"]
    # a different configuration in the same checkpoint directory is refused
    with pytest.raises(PhevcalError, match="another configuration"):
        train(_cfg(cyc, tau=2.0), _handle(), work_dir=tmp_path / "c")


def test_agent_artifact_refuses_another_plant(cyc, tmp_path):
    cfg = _cfg(cyc, episodes=1)
    r = train(cfg, _handle(), work_dir=tmp_path / "w")
    man = save_agent(r, cfg, _handle(), tmp_path / "agent" / "v1")
    assert man["plant"]["sha256"] == "a" * 64
    pol = load_agent(tmp_path / "agent" / "v1", _handle())
    obs = np.zeros(pol.manifest["observation_dim"], np.float32)
    assert 0.5 <= float(pol(obs)[0]) <= 2.0
    with pytest.raises(PhevcalError, match="trained on plant"):
        load_agent(tmp_path / "agent" / "v1", _handle("b" * 64))


def test_n_step_targets_reach_td3_and_survive_resume(cyc, tmp_path):
    from stable_baselines3.common.buffers import NStepReplayBuffer
    part = train(_cfg(cyc, n_steps=5), _handle(), work_dir=tmp_path / "n", max_episodes_this_call=1)
    rb = part["model"].replay_buffer
    assert isinstance(rb, NStepReplayBuffer) and rb.n_steps == 5 and rb.gamma == 0.995
    rest = train(_cfg(cyc, n_steps=5), _handle(), work_dir=tmp_path / "n")
    # the resumed learner (not the re-loaded best policy) still uses 5-step targets
    from stable_baselines3 import TD3
    resumed = TD3.load(tmp_path / "n" / "model.zip", device="cpu")
    assert resumed.replay_buffer_class is NStepReplayBuffer and resumed.replay_buffer_kwargs["n_steps"] == 5
    assert rest["resumed_from"] == 1 and rest["done"]
    # one-step TD3 (the paper's) stays the default
    one = train(_cfg(cyc, episodes=1), _handle(), work_dir=tmp_path / "o")
    assert not isinstance(one["model"].replay_buffer, NStepReplayBuffer)
