"""Environments: gymnasium check_env, same-seed determinism, reward of Eq. (25), episode = one cycle."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from phevcal.control import analytic
from phevcal.cycles import load_cycle
from phevcal.env.envs import ConventionalRLEnv, ObservationNoise, RLECMSEnv
from phevcal.evaluate.rollout import QuasiStaticPlant, cycle_steps


def _make(cls, n=200, **kw):
    veh = analytic.vehicle()
    v, a = cycle_steps(load_cycle("nedc"))
    v, a = v[:n], a[:n]
    plant = QuasiStaticPlant(veh, 1.0, candidates=analytic.evaluate_candidates)
    return cls(plant, veh, v, a, demand_kw=analytic.demand_kw(v, a), candidates=analytic.evaluate_candidates,
               p_bat_grid_kw=np.linspace(-60, 60, 41), soc_dot=analytic.soc_dot_per_s,
               power_feasible=analytic.power_feasible, **kw)


@pytest.mark.parametrize("cls", [RLECMSEnv, ConventionalRLEnv])
def test_check_env_passes(cls):
    check_env(_make(cls, soc0_spread_frac=0.02), skip_render_check=True)


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    traj = [obs]
    rew = []
    i = 0
    while True:
        obs, r, term, trunc, info = env.step(actions[i % len(actions)])
        traj.append(obs)
        rew.append(r)
        i += 1
        if term or trunc:
            return np.array(traj), np.array(rew), info


@pytest.mark.parametrize("cls,acts", [(RLECMSEnv, [[0.7], [1.3], [1.9]]), (ConventionalRLEnv, [[0.0], [30.0]])])
def test_same_seed_same_episode(cls, acts):
    e1, e2 = _make(cls, soc0_spread_frac=0.03), _make(cls, soc0_spread_frac=0.03)
    o1, r1, i1 = _episode(e1, 7, acts)
    o2, r2, i2 = _episode(e2, 7, acts)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    o3, _, _ = _episode(e1, 8, acts)
    assert not np.array_equal(o1[0], o3[0])    # another seed draws another initial SOC
    assert i1["t_index"] == 200                # episode = the whole (truncated here) cycle


def test_reward_is_eq25_and_decision_interval_holds_action():
    env = _make(RLECMSEnv, decision_s=5.0, tau=3.0)
    obs, _ = env.reset(options={"soc0_frac": 0.30})
    _, r, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["t_index"] == 5
    # soc below target -> penalty 3 * dSOC^2 per second, plus fuel in L/s, times the scale 10
    dsoc = info["soc_frac"] - 0.34
    assert dsoc < 0
    assert r <= -10 * 3.0 * dsoc ** 2 * 4.0   # at least 4 of the 5 seconds below target


def test_noise_wrapper_is_seeded_and_scaled():
    env = ObservationNoise(_make(RLECMSEnv), 20.0, seed=1)
    clean = _make(RLECMSEnv)
    o, _ = env.reset(seed=0)
    c, _ = clean.reset(seed=0)
    d = o - c
    assert 0.02 < np.std(d) < 0.6
    env2 = ObservationNoise(_make(RLECMSEnv), 20.0, seed=1)
    o2, _ = env2.reset(seed=0)
    assert np.array_equal(o, o2)


@pytest.mark.parametrize("strategy,cls,acts", [("rl-ecms", RLECMSEnv, [0.8, 1.2, 1.6]),
                                                ("rl", ConventionalRLEnv, [0.0, 20.0, 45.0])])
def test_batched_vec_env_matches_scalar_env(strategy, cls, acts):
    from phevcal.env.batched import BatchedPlantVecEnv
    veh = analytic.vehicle()
    v, a = cycle_steps(load_cycle("nedc"))
    v, a = v[:120], a[:120]
    kw = dict(demand_kw=analytic.demand_kw(v, a), candidates=analytic.evaluate_candidates,
              p_bat_grid_kw=np.linspace(-60, 60, 41), soc_dot=analytic.soc_dot_per_s,
              power_feasible=analytic.power_feasible, decision_s=3.0, soc_target_frac=0.5)
    vec = BatchedPlantVecEnv(strategy, QuasiStaticPlant(veh, 1.0, candidates=analytic.evaluate_candidates), veh, v, a,
                             n_envs=3, **kw)
    ob = vec.reset()
    rs = []
    for _ in range(40):
        vec.step_async(np.array(acts, np.float32)[:, None])
        ob2, r, d, infos = vec.step_wait()
        rs.append(r)
        if d.all():
            break
    assert d.all() and "episode_return" in infos[0]
    for i, act in enumerate(acts):
        env = cls(QuasiStaticPlant(veh, 1.0, candidates=analytic.evaluate_candidates), veh, v, a, **kw)
        o, _ = env.reset()
        assert np.allclose(o, ob[i], atol=1e-6)
        ret = 0.0
        for j in range(40):
            o, r, term, _, _ = env.step(np.array([act], np.float32))
            assert np.isclose(r, rs[j][i], rtol=1e-5, atol=1e-5)
            ret += r
            if term:
                break
        assert np.isclose(ret, infos[i]["episode_return"], rtol=1e-5)
