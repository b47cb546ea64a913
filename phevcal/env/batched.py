"""A batched vector environment: B episodes of the same cycle stepped together on one batched plant.

``BatchedPlantVecEnv`` is a stable-baselines3 ``VecEnv`` with the same observation, action and
reward as ``RLECMSEnv`` / ``ConventionalRLEnv`` (phevcal.env.envs; the module docstring there has the
tables), but the B environments share one plant of batch B (PhysicsPlant(batch=B), the hybrid plant
with batch=B, or the quasi-static plant) and one ``CycleCandidates`` table, and run in lockstep over
the cycle (every episode has the same length, so all B end and reset together). Initial SOCs differ
per environment (target +- ``soc0_spread_frac``, from the env's seeded generator), which is where
the B episodes' experience differs besides the agent's exploration noise.

Why: the plant's cost per step hardly grows with B, so B episodes cost about as much wall time as
one (benchmarks/bench_control.py measures the steps/s against the one-env loop).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from phevcal.control.ecms import LAMBDA_MAX, LAMBDA_MIN, CycleCandidates, battery_power_grid_kw
from phevcal.units import GASOLINE_DENSITY_GPL


class BatchedPlantVecEnv(VecEnv):
    def __init__(self, strategy, plant, veh, speed_mps, accel_mps2, *, n_envs, demand_kw=None, soc_target_frac=0.34,
                 tau=3.0, decision_s=1.0, soc0_spread_frac=0.0, reward_scale=10.0, candidates=None, soc_dot=None,
                 power_feasible=None, p_bat_grid_kw=None, t_avg_s=30.0, t_fx_s=120.0, n_fx=4, p_eng_max_kw=120.0,
                 coolant0_c=90.0, ambient_c=25.0, seed=0):
        self.strategy = strategy
        self.plant, self.veh, self.B = plant, veh, int(n_envs)
        self.dt_s = float(plant.dt_s)
        self.speed = np.asarray(speed_mps, float)
        self.accel = np.asarray(accel_mps2, float)
        if demand_kw is None:
            from phevcal.evaluate.rollout import default_demand_fn
            demand_kw = default_demand_fn(veh)(self.speed, self.accel)
        self.demand = np.asarray(demand_kw, float)
        self.n = self.speed.size
        self.hold = max(1, int(round(decision_s / self.dt_s)))
        self.soc_target, self.tau, self.spread = float(soc_target_frac), float(tau), float(soc0_spread_frac)
        self.reward_scale = float(reward_scale)
        self.p_eng_max_kw = float(p_eng_max_kw)
        self.coolant0_c, self.ambient_c = coolant0_c, ambient_c
        grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        self.cc = CycleCandidates(veh, self.speed, self.accel, p_bat_grid_kw=grid, soc_nominal_frac=soc_target_frac,
                                  candidates=candidates, soc_dot=soc_dot, power_feasible=power_feasible, dt_s=self.dt_s)
        self.dist_total_m = float(np.sum(self.speed) * self.dt_s)
        self.dist_rem_m = np.cumsum((self.speed * self.dt_s)[::-1])[::-1]
        idx = np.arange(self.n)
        n_avg = max(1, int(round(t_avg_s / self.dt_s)))
        csum = np.concatenate([[0.0], np.cumsum(self.demand)])
        lo = np.maximum(0, idx - n_avg)
        self._p_avg = np.where(idx > 0, (csum[idx] - csum[lo]) / np.maximum(idx - lo, 1), 0.0)
        w = max(1, int(round(t_fx_s / n_fx / self.dt_s)))
        vpad = np.concatenate([self.speed, np.zeros(n_fx * w)])
        vs = np.concatenate([[0.0], np.cumsum(vpad)])
        self._vfx = np.stack([(vs[idx + (j + 1) * w] - vs[idx + j * w]) / w for j in range(n_fx)], axis=1)
        if strategy == "rl-ecms":
            act = spaces.Box(LAMBDA_MIN, LAMBDA_MAX, shape=(1,), dtype=np.float32)
            obs = spaces.Box(-10.0, 10.0, shape=(5 + n_fx,), dtype=np.float32)
        else:
            act = spaces.Box(0.0, self.p_eng_max_kw, shape=(1,), dtype=np.float32)
            obs = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)
        self.render_mode = None
        super().__init__(self.B, obs, act)
        self.rng = np.random.default_rng(seed)
        self._actions = None
        self.k = 0

    # --- observations (vectorised forms of the scalar envs' _obs)
    def _obs(self):
        k = min(self.k, self.n - 1)
        dsoc = (self.soc - self.soc_target) / 0.05
        if self.strategy == "rl-ecms":
            cols = [np.full(self.B, self._p_avg[k] / 50.0)] + [np.full(self.B, x / 30.0) for x in self._vfx[k]] + \
                [self.p_ice / 60.0, np.full(self.B, self.speed[k] / 30.0),
                 np.full(self.B, self.dist_rem_m[k] / max(self.dist_total_m, 1.0)), dsoc]
        else:
            cols = [np.full(self.B, self.speed[k] / 30.0), np.full(self.B, self.accel[k] / 3.0), dsoc]
        return np.clip(np.stack(cols, axis=1), -10.0, 10.0).astype(np.float32)

    def reset(self):
        self.soc0 = self.soc_target + (self.rng.uniform(-self.spread, self.spread, self.B) if self.spread > 0
                                       else np.zeros(self.B))
        self.plant.reset(soc_frac=self.soc0.copy(), coolant_temp_c=np.full(self.B, self.coolant0_c),
                         ambient_temp_c=np.full(self.B, self.ambient_c))
        self.soc = self.soc0.copy()
        self.p_ice = np.zeros(self.B)
        self.k = 0
        self.ep_ret = np.zeros(self.B)
        self.ep_fuel = np.zeros(self.B)
        return self._obs()

    def step_async(self, actions):
        self._actions = np.asarray(actions, float).reshape(self.B, -1)[:, 0]

    def step_wait(self):
        r = np.zeros(self.B)
        for _ in range(self.hold):
            if self.k >= self.n:
                break
            k = self.k
            if self.strategy == "rl-ecms":
                o = self.cc.split(k, self.soc, np.clip(self._actions, LAMBDA_MIN, LAMBDA_MAX))
            else:
                o = self.cc.nearest_engine_power(k, self.soc, np.clip(self._actions, 0.0, self.p_eng_max_kw))
            out = self.plant.step(np.full(self.B, self.speed[k]), np.full(self.B, self.accel[k]), o["p_bat_req_kw"],
                                  o["mode"])
            f = np.broadcast_to(np.asarray(out["fuel_rate_gps"], float), (self.B,))
            self.soc = np.broadcast_to(np.asarray(out["soc_frac"], float), (self.B,)).copy()
            self.p_ice = np.broadcast_to(np.asarray(out.get("eng_power_kw", 0.0), float), (self.B,)).copy()
            d = self.soc - self.soc_target
            pen = np.where(d < 0, d * d, 0.0)
            r -= (f / GASOLINE_DENSITY_GPL + self.tau * pen) * self.dt_s
            self.ep_fuel += f * self.dt_s
            self.k += 1
        r *= self.reward_scale
        self.ep_ret += r
        done = self.k >= self.n
        obs = self._obs()
        infos = [{} for _ in range(self.B)]
        if done:
            for i in range(self.B):
                infos[i] = {"terminal_observation": obs[i], "TimeLimit.truncated": False,
                            "episode_return": float(self.ep_ret[i]), "episode_fuel_g": float(self.ep_fuel[i]),
                            "final_soc_frac": float(self.soc[i])}
            obs = self.reset()
        return obs, r.astype(np.float32), np.full(self.B, done), infos

    # --- VecEnv boilerplate
    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def seed(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        return [seed] * self.B
