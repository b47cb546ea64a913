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
